"""Is a simulator setting converged? Keypoint trajectories against a finer reference.

The simulator's accuracy bound (the convergence test of ``tests/test_softsim_physics.py``)
is: at the production settings, every keypoint stays within 2 % of the distal keypoint's
travel of a run with a 4x finer time step and 4x the Newton iterations, run to the end
(no early stop, every finger at the most steps). This module makes that check a tool, for
any settings, materials and cable commands:

    from softsim.tools.convergence import check_convergence
    res = check_convergence([6e5], [0.45], cable)   # cable [B, T] m at 8 Hz
    res.error                                       # [B] fraction of the tip's travel

and draws it (``plot_convergence``). The command line checks the production settings
(or ``--sim KEY=VALUE`` overrides) on the fastest motion, a full 1 Hz pull, at the
stiffest material corner and on a babbling trial of the datasets, and writes the figure
and the numbers; ``--corners`` runs the pull at all four :data:`MATERIAL_CORNERS`::

    python -m softsim.tools.convergence --out docs/img/convergence.png --json convergence.json
    python -m softsim.tools.convergence --corners --out c.png --json c.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from softsim.cli import add_sim_argument, settings_with
from softsim.device import add_device_argument, warp_device

if TYPE_CHECKING:
    from softsim.solver import SimConfig

__all__ = [
    "BOUND",
    "MATERIAL_CORNERS",
    "ConvergenceResult",
    "check_convergence",
    "keypoint_gap",
    "plot_convergence",
    "reference_settings",
    "tip_travel",
]

#: The accuracy bound: a fraction of the distal keypoint's travel.
BOUND = 0.02

#: (Young's modulus Pa, Poisson ratio) at the corners of the simulator's checked material
#: range (``tests/test_softsim_physics.py`` asserts the bound at each): soft, middle,
#: stiff, stiff and near-incompressible.
MATERIAL_CORNERS = ((3e5, 0.30), (6e5, 0.45), (1.2e6, 0.30), (1.2e6, 0.49))

MM = 1000.0  # metres -> millimetres for display


def reference_settings(settings: SimConfig, refine: int = 4) -> SimConfig:
    """``settings`` with ``refine`` x the steps per frame and the Newton iterations, every
    iteration run (``newton_tolerance=0``) and every finger at the most steps
    (``pull_per_step=0``)."""
    if not (isinstance(refine, int) and refine >= 1):
        raise ValueError(f"refine must be an int >= 1, got {refine!r}")
    return replace(
        settings,
        substeps=refine * settings.substeps,
        iterations=refine * settings.iterations,
        newton_tolerance=0.0,
        pull_per_step=0.0,
    )


def tip_travel(keypoints: np.ndarray) -> np.ndarray:
    """[B]: the distal keypoint's largest distance from its frame-0 position, from
    ``keypoints`` [B, T, 3, 3] (proximal, middle, distal)."""
    k = np.asarray(keypoints, dtype=np.float64)
    return np.linalg.norm(k[:, :, 2] - k[:, :1, 2], axis=-1).max(axis=1)


def keypoint_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[B, T]: the largest distance between two runs' keypoints [B, T, 3, 3] in each frame."""
    a, b = (np.asarray(x, dtype=np.float64) for x in (a, b))
    if a.shape != b.shape:
        raise ValueError(f"keypoints differ in shape: {a.shape} vs {b.shape}")
    return np.linalg.norm(a - b, axis=-1).max(axis=-1)


@dataclass(frozen=True)
class ConvergenceResult:
    """A check of ``settings`` against ``reference`` on B fingers over T frames."""

    time: np.ndarray
    """[T] s."""
    keypoints: np.ndarray
    """[B, T, 3, 3] m at the settings checked."""
    reference: np.ndarray
    """[B, T, 3, 3] m at the reference settings."""
    cable: np.ndarray
    """[B, T] m, the commands."""
    youngs_modulus: np.ndarray
    """[B] Pa."""
    poisson_ratio: np.ndarray
    """[B]."""
    substeps: np.ndarray
    """[B] BDF2 steps per frame each finger took at the settings checked."""
    settings: SimConfig
    """The settings checked."""
    reference_settings: SimConfig
    """The reference's settings (:func:`reference_settings`)."""
    seconds: tuple[float, float]
    """Wall time of the checked and the reference run, s."""

    @property
    def travel(self) -> np.ndarray:
        """[B] m: the reference's :func:`tip_travel`."""
        return tip_travel(self.reference)

    @property
    def error_over_time(self) -> np.ndarray:
        """[B, T]: :func:`keypoint_gap` as a fraction of each finger's travel."""
        return keypoint_gap(self.keypoints, self.reference) / self.travel[:, None]

    @property
    def error(self) -> np.ndarray:
        """[B]: the largest of :attr:`error_over_time` (the bound holds where < BOUND)."""
        return self.error_over_time.max(axis=1)

    def summary(self) -> dict:
        """JSON-ready numbers: per finger its material, steps, travel and error."""
        fingers = [
            {
                "youngs_modulus": float(e),
                "poisson_ratio": float(nu),
                "substeps": int(s),
                "travel_mm": float(t * MM),
                "error": float(err),
            }
            for e, nu, s, t, err in zip(
                self.youngs_modulus,
                self.poisson_ratio,
                self.substeps,
                self.travel,
                self.error,
                strict=True,
            )
        ]
        return {
            "bound": BOUND,
            "settings": asdict(self.settings),
            "reference_settings": asdict(self.reference_settings),
            "frames": len(self.time),
            "seconds": list(self.seconds),
            "fingers": fingers,
        }


def check_convergence(
    youngs_modulus,
    poisson_ratio,
    cable,
    settings: SimConfig | None = None,
    refine: int = 4,
    fps: float = 8.0,
    mesh=None,
    device: str = "cpu",
) -> ConvergenceResult:
    """Simulate ``cable`` [B, T] m on fingers of ``youngs_modulus`` [B] Pa and
    ``poisson_ratio`` [B] at ``settings`` (default :class:`SimConfig`) and at
    :func:`reference_settings` (``refine`` x finer), on ``mesh`` (default the finger at
    resolution 1). Raises the simulator's ``ValueError`` for bad input."""
    from softsim.mesh import finger_mesh
    from softsim.solver import FingerSimulator, SimConfig

    settings = SimConfig() if settings is None else settings
    fine = reference_settings(settings, refine)
    mesh = finger_mesh(resolution=1) if mesh is None else mesh
    runs, seconds = [], []
    for s in (settings, fine):
        t0 = time.perf_counter()
        runs.append(
            FingerSimulator(mesh, s, device=device).run(youngs_modulus, poisson_ratio, cable, fps)
        )
        seconds.append(time.perf_counter() - t0)
    a, b = runs
    cable = np.asarray(cable, dtype=np.float64)
    return ConvergenceResult(
        time=np.arange(cable.shape[1]) / fps,
        keypoints=a.keypoints.astype(np.float64),
        reference=b.keypoints.astype(np.float64),
        cable=cable,
        youngs_modulus=np.broadcast_to(np.asarray(youngs_modulus, float), len(cable)).copy(),
        poisson_ratio=np.broadcast_to(np.asarray(poisson_ratio, float), len(cable)).copy(),
        substeps=np.asarray(a.substeps),
        settings=settings,
        reference_settings=fine,
        seconds=(seconds[0], seconds[1]),
    )


def plot_convergence(result: ConvergenceResult, titles: list[str] | None = None) -> Figure:
    """One column per finger: the keypoints' x and z [mm] over time at the checked settings
    (solid) and the reference (dashed), the cable command, and the error over time as a
    percentage of the tip's travel against the 2 % bound."""
    b = len(result.keypoints)
    titles = titles or [f"finger {i}" for i in range(b)]
    if len(titles) != b:
        raise ValueError(f"titles: {b} needed, got {len(titles)}")
    fig = Figure(figsize=(4.2 * b, 6.4), layout="constrained")
    axes = fig.subplots(2, b, squeeze=False, sharex="col", height_ratios=[2.2, 1])
    colors = ("#4c72b0", "#dd8452", "#55a868")
    s, r = result.settings, result.reference_settings
    for i in range(b):
        top, bottom = axes[0, i], axes[1, i]
        for k, (name, c) in enumerate(zip(("proximal", "middle", "distal"), colors, strict=True)):
            for axis, style in ((0, "x"), (2, "z")):
                label = f"{name} {style}" if i == 0 else None
                top.plot(result.time, MM * result.keypoints[i, :, k, axis], color=c,
                         lw=1.6 if axis == 2 else 1.0, label=label)  # fmt: skip
                top.plot(result.time, MM * result.reference[i, :, k, axis], color="k",
                         ls="--", lw=0.7)  # fmt: skip
        top.set_title(
            f"{titles[i]}\nE = {result.youngs_modulus[i] / 1e3:g} kPa, "
            f"nu = {result.poisson_ratio[i]:g}, {result.substeps[i]} steps/frame",
            fontsize=9,
        )
        top.set_ylabel("keypoint x, z [mm]")
        pull = top.twinx()
        pull.plot(result.time, MM * result.cable[i], color="0.6", lw=0.8, ls=":")
        pull.set_ylabel("cable shortening [mm]", color="0.5", fontsize=8)
        err = 100 * result.error_over_time[i]
        bottom.plot(result.time, err, color="#c44e52")
        bottom.axhline(100 * BOUND, color="k", lw=0.8, ls="--")
        bottom.text(result.time[0], 100 * BOUND, " bound", va="bottom", fontsize=8)
        bottom.set_ylim(0, max(100 * BOUND * 1.25, 1.1 * err.max()))
        bottom.set_xlabel("time [s]")
        bottom.set_ylabel("error [% of tip travel]")
        bottom.set_title(f"max {err.max():.2f} %", fontsize=9)
    axes[0, 0].legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle(
        f"{s.substeps} steps x {s.iterations} iterations (early stop {s.newton_tolerance:g} m, "
        f"pull_per_step {s.pull_per_step:g}) against {r.substeps} x {r.iterations} (dashed)",
        fontsize=10,
    )
    return fig


def _default_cases(frames: int, fps: float, corners: bool = False):
    """(E [B], nu [B], cable [B, T], titles): the fastest motion at the stiff,
    near-incompressible corner and at the soft one (``corners``: at every one of
    :data:`MATERIAL_CORNERS`), and the busiest babbling finger (the largest command range)
    of the training split's first 8 hands, at its own material."""
    from softsim import protocol
    from softsim.cable import MAX_PULL
    from softsim.tools.realism import full_pull_signal

    pull = full_pull_signal(frames, fps, [1.0], MAX_PULL)[0]
    cfg = protocol.ProtocolConfig(frames=frames, fps=fps)
    hands = protocol.split_plan("train", cfg)[:8]
    commands = [
        (h, f, c * 1e-3) for h in hands for f, c in enumerate(protocol.sample_actions(h, cfg))
    ]
    hand, finger, babble = max(commands, key=lambda x: np.ptp(x[2]))
    materials = MATERIAL_CORNERS if corners else ((1.2e6, 0.49), (3e5, 0.30))
    cable = np.stack([pull] * len(materials) + [babble])
    e = np.array([m[0] for m in materials] + [hand.youngs_modulus])
    nu = np.array([m[1] for m in materials] + [hand.poisson_ratio])
    titles = ["full pull at 1 Hz"] * len(materials) + [
        f"babbling (train hand {hands.index(hand)}, finger {finger})"
    ]
    return e, nu, cable, titles


def build_parser() -> argparse.ArgumentParser:
    """The command line (``python -m softsim.tools.convergence --help``)."""
    p = argparse.ArgumentParser(
        prog="python -m softsim.tools.convergence",
        description="Check simulator settings against a finer reference; draw the check.",
    )
    p.add_argument("--out", type=Path, required=True, help="figure path (PNG)")
    p.add_argument("--json", type=Path, default=None, help="write the numbers here")
    p.add_argument("--frames", type=int, default=40, help="frames per trial (>= 2)")
    p.add_argument("--fps", type=float, default=8.0, help="frame rate, Hz")
    p.add_argument("--refine", type=int, default=4, help="reference refinement (>= 1)")
    p.add_argument(
        "--corners",
        action="store_true",
        help="the pull at all four material corners (3e5/0.30, 6e5/0.45, 1.2e6/0.30, "
        "1.2e6/0.49 Pa/-) instead of the stiff and the soft one",
    )
    add_device_argument(p)
    p.add_argument("--dpi", type=int, default=110, help="dots per inch")
    add_sim_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    p = build_parser()
    a = p.parse_args(argv)
    if a.frames < 2:
        p.error(f"--frames must be >= 2, got {a.frames}")
    try:
        settings = settings_with(dict(a.sim))
        e, nu, cable, titles = _default_cases(a.frames, a.fps, a.corners)
        device = warp_device(a.device)
        res = check_convergence(e, nu, cable, settings, a.refine, a.fps, device=device)
    except ValueError as err:
        p.error(str(err))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    plot_convergence(res, titles).savefig(a.out, dpi=a.dpi)
    summary = res.summary()
    for title, f in zip(titles, summary["fingers"], strict=True):
        f["case"] = title
        verdict = "within" if f["error"] < BOUND else "OUTSIDE"
        print(
            f"{title:28s} E={f['youngs_modulus']:g} nu={f['poisson_ratio']:g}: "
            f"{f['substeps']} steps/frame, travel {f['travel_mm']:.1f} mm, "
            f"error {100 * f['error']:.2f} % ({verdict} the {100 * BOUND:g} % bound)"
        )
    print(f"wrote {a.out} ({res.seconds[0]:.1f} s checked, {res.seconds[1]:.1f} s reference)")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.json.with_suffix(a.json.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=1))
        tmp.replace(a.json)
    return 0 if np.all(res.error < BOUND) else 1


if __name__ == "__main__":
    raise SystemExit(main())
