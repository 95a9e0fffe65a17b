"""scripts/ab_bench.py: another revision's NRI model and inference snapshot timed beside
this one's (here this revision's own files, so the predictions agree)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import smgraph.models.nri as this_nri
import smgraph.models.nri_inference as this_inference
from smgraph.models.nri_inference import PRECISIONS, bf16_supported

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "ab_bench.py"
SMALL = ["--repeats", "1", "--warmup", "0", "--steps", "2", "--nodes", "8"]
TOLERANCE = {"fp32": 1e-5, "bf16": 2e-2, "int8": 3e-2}  # as test_nri_inference


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env
    )


def test_previous_inference_rows_beside_this_revisions(tmp_path):
    out = tmp_path / "ab.json"
    run = _run("--inference", this_inference.__file__, "--trained-steps", "0", *SMALL,
               "--json", str(out))  # fmt: skip
    assert run.returncode == 0, run.stderr
    inference = json.loads(out.read_text())["inference"]
    assert inference["previous"] == this_inference.__file__
    variants = {(r["model"], r["variant"]) for r in inference["results"]}
    assert ("nri-rnn", "previous int8") in variants
    precisions = [p for p in PRECISIONS if p != "bf16" or bf16_supported()]
    for p in precisions:
        assert ("nri-rnn decoder-only", f"previous {p}") in variants
    for r in inference["results"]:
        if r["variant"].startswith("previous"):
            precision = r["variant"].split()[1]
            assert r["cpu_median_ms"] > 0
            assert r["max_rel_diff"] < TOLERANCE[precision]


def test_nri_against_itself_predicts_the_same(tmp_path):
    out = tmp_path / "ab.json"
    run = _run("--nri", this_nri.__file__, *SMALL, "--json", str(out))
    assert run.returncode == 0, run.stderr
    report = json.loads(out.read_text())
    rows = report["against"]["results"]
    assert {r["model"] for r in rows} >= {"nri-rnn", "nri-mlp decoder-only"}
    for r in rows:
        assert r["max_rel_diff"] == 0.0 and r["cpu_speedup"] > 0
    assert "native_int8_path" in report["machine"]


@pytest.mark.parametrize(
    ("args", "message"),
    [([], "--nri, --inference"), (["--nri", "missing.py"], "no such file")],
)
def test_bad_arguments_are_clear_errors(args, message):
    run = _run(*args)
    assert run.returncode == 2 and message in run.stderr
