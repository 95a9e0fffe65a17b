"""smgraph.summary on hand-written evaluation JSONs: row order, copied numbers, training
time from metrics.jsonl, the reading, clear errors, and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from smgraph.summary import collect, format_markdown, main, reading, write_summary


def _result(model: str, split: str, scale: float, edges: str | None = None, **kw) -> dict:
    steps = kw.pop("steps", 10)
    res = {
        "model": model,
        "edges": edges,
        "split": split,
        "steps": steps,
        "mse": [scale * (k + 1) for k in range(steps)],
        "msen": [scale * 100 * (k + 1) for k in range(steps)],
        "edge_accuracy": None,
        "edge_f1": None,
        "n_samples": 7,
    }
    res.update(kw)
    return res


def _write(folder: Path, name: str, value: dict) -> Path:
    path = folder / name
    path.write_text(json.dumps(value))
    return path


@pytest.fixture
def results(tmp_path: Path) -> Path:
    run = tmp_path / "runs" / "nri"
    run.mkdir(parents=True)
    lines = [{"epoch": e, "seconds": s} for e, s in enumerate([1.25, 2.5, 3.0])]
    (run / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    out = tmp_path / "results"
    out.mkdir()
    nri = {"edge_accuracy": 0.995, "edge_f1": 0.98, "checkpoint": str(run / "checkpoint.pt")}
    _write(out, "nri_test_base.json", _result("nri-rnn", "test_base", 1e-4, "supervised", **nri))
    _write(out, "mlp_test_base.json", _result("mlp", "test_base", 2e-4))
    _write(out, "last_test_base.json", _result("last", "test_base", 5e-4))
    _write(out, "nri_test_shuffle.json", _result("nri-rnn", "test_shuffle", 3e-4, "supervised"))
    _write(out, "last_test_shuffle.json", _result("last", "test_shuffle", 4e-4))
    _write(out, "generation.json", {"total": {"samples": 3}})  # not an evaluation
    return out


def test_rows_are_ordered_and_copied_from_the_jsons(results: Path) -> None:
    rows = collect(results)
    assert [(r.split, r.model) for r in rows] == [
        ("test_base", "last"),
        ("test_base", "mlp"),
        ("test_base", "nri-rnn"),
        ("test_shuffle", "last"),
        ("test_shuffle", "nri-rnn"),
    ]
    for row in rows:
        src = json.loads((results / row.source).read_text())
        assert row.mse == src["mse"][9] and row.msen == src["msen"][9]
        assert row.edge_accuracy == src["edge_accuracy"] and row.edge_f1 == src["edge_f1"]
    nri = rows[2]
    assert nri.label == "NRI-rnn, supervised"
    assert nri.train_seconds == pytest.approx(6.75) and nri.epochs == 3
    assert rows[0].train_seconds is None  # no run folder: shown as "-"
    assert collect(results, steps=3)[1].mse == pytest.approx(6e-4)


def test_markdown_holds_every_row_with_last_as_reference(results: Path) -> None:
    text = format_markdown(collect(results))
    assert "**test_base** (7 hands, 10 predicted steps)" in text
    assert "| last position (reference) | 5.000e-03 | 0.500 | 1.000 | - | - | - |" in text
    assert "| MLP | 2.000e-03 | 0.200 | 0.400 | - | - | - |" in text
    nri = "| NRI-rnn, supervised | 1.000e-03 | 0.100 | 0.200 | 0.995 | 0.980 | 6.8 s, 3 epochs |"
    assert nri in text
    assert text.count("| last position (reference) |") == 2


def test_reading_names_the_best_model(results: Path) -> None:
    lines = reading(collect(results))
    assert lines[0].startswith("test_base: best MSE_10 is NRI-rnn, supervised (0.001, 0.20 of")
    assert "next MLP (0.002)" in lines[0]
    assert "edge accuracy 0.995, F1 0.980" in lines[0]
    assert lines[1].startswith("test_shuffle: best MSE_10 is NRI-rnn, supervised")


def test_write_summary_and_cli(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = write_summary(results)
    assert (results / "summary.md").read_text() == summary["markdown"]
    saved = json.loads((results / "summary.json").read_text())
    assert len(saved["rows"]) == 5 and saved["steps"] == 10
    assert main([str(results)]) == 0  # summary.json of the first call is skipped
    assert capsys.readouterr().out == summary["markdown"]


def test_clear_errors(results: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(FileNotFoundError, match="no results folder"):
        collect(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no evaluation JSON"):
        collect(empty)
    with pytest.raises(ValueError, match="holds 10 steps, the summary asks for MSE_12"):
        collect(results, steps=12)
    with pytest.raises(ValueError, match="steps must be an int"):
        collect(results, steps=0)
    _write(results, "again.json", _result("mlp", "test_base", 1.0))
    both = r"again\.json and mlp_test_base\.json both hold MLP on test_base"
    with pytest.raises(ValueError, match=both):
        collect(results)
    (results / "broken.json").write_text("{")
    assert main([str(results)]) == 2
    assert "broken.json is not valid JSON" in capsys.readouterr().err
