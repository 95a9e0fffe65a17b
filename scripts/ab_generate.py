"""Time ``softsim.generate`` with another copy of the softsim package beside this one.

    git archive REV softsim | tar -x -C /tmp/before
    python scripts/ab_generate.py /tmp/before --rounds 3 --json ab.json -- --splits valid

Each round runs the generator once with the other copy's package and once with this
checkout's, in fresh processes back to back (the order alternating from round to
round), with the arguments after ``--`` (the output goes to a temporary folder), so a
shared machine's load hits both alike. Per run it records the wall time, the CPU time
of the process and its children (all threads) and the generator's report
(``--report``: finger-seconds, steps per frame, Newton iterations); per round the
speed-ups, current over baseline, in wall and in CPU time. Both runs start from a
temporary working directory, so neither checkout's package shadows the other's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(HERE))

from softsim.machine import cpu_model  # noqa: E402


def run_once(root: Path, args: list[str], tmp: Path, name: str) -> dict:
    """One generator run with the softsim package under ``root``: its times and report."""
    out, report = tmp / f"{name}_data", tmp / f"{name}_report.json"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(HERE), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "softsim.generate", "--out", str(out), "--overwrite",
           "--no-progress", "--report", str(report), *args]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=tmp, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed with status {status}")
    return {
        "softsim_dir": str(root),
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "load_average": os.getloadavg(),
        "report": json.loads(report.read_text()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("baseline", type=Path, help="folder holding the other softsim package")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", type=Path, required=True, help="write the runs here")
    argv = sys.argv[1:] if argv is None else list(argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    a = p.parse_args(argv[:cut])
    a.args = argv[cut + 1 :]  # softsim.generate's arguments
    if not (a.baseline / "softsim" / "generate.py").is_file():
        p.error(f"{a.baseline} holds no softsim/generate.py")
    if a.rounds < 1:
        p.error(f"--rounds must be >= 1, got {a.rounds}")
    rounds = []
    cpu = cpu_model()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            order = [("baseline", a.baseline.resolve()), ("current", HERE)]
            entry = {}
            for name, root in order if r % 2 == 0 else order[::-1]:
                entry[name] = run_once(root, a.args, Path(tmp), name)
            b, c = entry["baseline"], entry["current"]
            entry["speedup_wall"] = b["wall_s"] / c["wall_s"]
            entry["speedup_cpu"] = b["cpu_s"] / c["cpu_s"]
            print(
                f"round {r}: baseline {b['wall_s']:.1f} s wall / {b['cpu_s']:.1f} s CPU, "
                f"current {c['wall_s']:.1f} / {c['cpu_s']:.1f}: speed-up "
                f"{entry['speedup_wall']:.2f}x wall, {entry['speedup_cpu']:.2f}x CPU",
                flush=True,
            )
            rounds.append(entry)
            a.json.write_text(json.dumps({"cpu": cpu, "args": a.args, "rounds": rounds}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
