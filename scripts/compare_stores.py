"""Compare two folders of generated stores array by array, bit for bit.

    python scripts/compare_stores.py BEFORE/ AFTER/ [--json out.json]

For every ``*.zarr`` store in either folder: the same arrays (names, dtypes, shapes) with
the same bytes, and the same attributes (``package_version`` and ``execution``, which say
how a store was made, not what it holds, are listed when they differ but do not fail).
Prints one line per store and exits 0 when everything matches, 1 otherwise. Used to
check that a change to the simulator or the generator leaves its data as it was.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import zarr

#: Attributes that record how a store was made (not compared bit for bit).
PROVENANCE = ("package_version", "execution")


def compare_store(a: Path, b: Path) -> dict:
    """The differences between stores ``a`` and ``b``: per array and attribute."""
    ga = zarr.open_group(str(a), mode="r")
    gb = zarr.open_group(str(b), mode="r")
    names_a, names_b = set(ga.array_keys()), set(gb.array_keys())
    out: dict = {"store": a.name, "arrays": len(names_a | names_b), "different": []}
    for name in sorted(names_a ^ names_b):
        out["different"].append(f"array {name} only in {'before' if name in names_a else 'after'}")
    for name in sorted(names_a & names_b):
        x, y = np.asarray(ga[name][...]), np.asarray(gb[name][...])
        if x.dtype != y.dtype or x.shape != y.shape:
            out["different"].append(f"{name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
        elif x.tobytes() != y.tobytes():
            diff = np.abs(x.astype(np.float64) - y.astype(np.float64))
            out["different"].append(
                f"{name}: {int((x != y).sum())} of {x.size} entries differ (most {diff.max():g})"
            )
    attrs_a, attrs_b = dict(ga.attrs), dict(gb.attrs)
    out["provenance"] = [
        k for k in PROVENANCE if json.dumps(attrs_a.get(k)) != json.dumps(attrs_b.get(k))
    ]
    for key in sorted(set(attrs_a) | set(attrs_b)):
        if key not in PROVENANCE and json.dumps(attrs_a.get(key)) != json.dumps(attrs_b.get(key)):
            out["different"].append(f"attribute {key}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--json", type=Path, default=None, help="write the comparison here")
    a = p.parse_args(argv)
    stores = sorted({s.name for d in (a.before, a.after) for s in d.glob("*.zarr")})
    if not stores:
        print(f"error: no *.zarr stores in {a.before} or {a.after}", file=sys.stderr)
        return 2
    results = []
    for name in stores:
        if not (a.before / name).is_dir() or not (a.after / name).is_dir():
            results.append({"store": name, "arrays": 0, "different": ["missing on one side"]})
        else:
            results.append(compare_store(a.before / name, a.after / name))
    same = all(not r["different"] for r in results)
    for r in results:
        state = "identical" if not r["different"] else "DIFFERENT: " + "; ".join(r["different"])
        extra = (
            f" (provenance differs: {', '.join(r['provenance'])})" if r.get("provenance") else ""
        )
        print(f"{r['store']:<20} {r['arrays']:>3} arrays  {state}{extra}")
    print("all stores identical" if same else "stores differ")
    if a.json is not None:
        a.json.write_text(json.dumps({"identical": same, "stores": results}, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
