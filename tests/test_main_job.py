"""The steps of scripts/main.sh after the datasets, through their Python entry points on
tiny toy stores: train last / MLP / supervised NRI-rnn, evaluate each on test_base and
test_shuffle (figures of NRI-rnn), then the summary: every row present, its numbers
those of the evaluation JSONs. (``SMGRAPH_SCALE=tiny bash scripts/main.sh`` runs the
same steps after simulating a tiny dataset; it takes minutes on a busy 2-core machine,
mostly starting Python eleven times, so CI runs the steps in one process.)"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from helpers import write_tiny_stores

from smgraph import evaluate, summary, train

ROOT = Path(__file__).resolve().parents[1]
SPLITS = ("test_base", "test_shuffle")
#: name -> the model flags of main.sh's tiny scale
MODELS = {
    "last": ["--model", "last"],
    "mlp": ["--model", "mlp", "--extra", '{"baseline_hidden": 8}', "--batch-size", "4"],
    "sup-nri-rnn": [
        "--model", "nri-rnn", "--edges", "supervised",
        "--encoder-hidden", "8", "--decoder-hidden", "8", "--batch-size", "4",
    ],
}  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("work")
    sizes = {"train": 8, "valid": 4, "test_base": 4, "test_shuffle": 4}
    data = write_tiny_stores(work / "data", sizes=sizes)
    results = work / "results"
    for name, flags in MODELS.items():
        argv = ["--data", str(data), "--out", str(work / "runs" / name), "--epochs", "1"]
        argv += ["--max-train-batches", "2", "--device", "cpu", "--no-progress", *flags]
        assert train.main(argv) == 0
        for split in SPLITS:
            argv = [str(work / "runs" / name), "--data", str(data), "--split", split]
            argv += ["--steps", "10", "--device", "cpu"]
            argv += ["--json", str(results / f"{name}_{split}.json")]
            if name == "sup-nri-rnn":
                argv += ["--plots", "--plots-dir", str(results / "plots" / f"{name}_{split}")]
            assert evaluate.main(argv) == 0
    return results


def test_summary_has_every_row_with_the_json_numbers(
    job: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert summary.main([str(job)]) == 0
    printed = capsys.readouterr().out
    saved = json.loads((job / "summary.json").read_text())
    assert (job / "summary.md").read_text() == printed == saved["markdown"]
    got = [(r["split"], r["model"]) for r in saved["rows"]]
    assert got == [(s, m) for s in SPLITS for m in ("last", "mlp", "nri-rnn")]
    for row in saved["rows"]:
        res = json.loads((job / row["source"]).read_text())
        assert (row["mse"], row["msen"]) == (res["mse"][9], res["msen"][9])
        assert (row["edge_accuracy"], row["edge_f1"]) == (res["edge_accuracy"], res["edge_f1"])
        run = Path(res["checkpoint"]).parent
        lines = (run / "metrics.jsonl").read_text().splitlines()
        assert row["train_seconds"] == sum(json.loads(line)["seconds"] for line in lines)
        assert f"| {row['mse']:.3e} | {row['msen']:.3f} |" in printed
        if row["model"] == "nri-rnn":
            assert f"| {row['edge_accuracy']:.3f} | {row['edge_f1']:.3f} |" in printed
        else:
            assert row["edge_accuracy"] is None
    assert printed.count("| last position (reference) |") == 2


def test_nri_figures_are_written(job: Path) -> None:
    for split in SPLITS:
        folder = job / "plots" / f"sup-nri-rnn_{split}"
        names = sorted(p.name for p in folder.glob("*.png"))
        assert names == ["adjacency.png", "error_per_step.png", "trajectories.png"]
        res = json.loads((job / f"sup-nri-rnn_{split}.json").read_text())
        assert sorted(Path(p).name for p in res["plots"]) == names


def test_main_sh_parses_and_names_every_scale() -> None:
    script = ROOT / "scripts" / "main.sh"
    done = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    text = script.read_text()
    for scale in ("paper", "small", "tiny"):
        assert f"\n    {scale})" in text and f"#   {scale} " in text
