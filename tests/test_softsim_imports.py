"""What importing softsim loads: never torch (the simulator is Warp and numpy), and no Warp
for the settings and the command-line pieces."""

import pkgutil
import subprocess
import sys

import softsim


def _loaded_after(modules: list[str], probe: list[str]) -> dict[str, bool]:
    """Which of ``probe`` are in ``sys.modules`` of a fresh interpreter after importing
    ``modules``."""
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in modules)
        + f"print(*[int(p in sys.modules) for p in {probe!r}])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return dict(zip(probe, (bool(int(x)) for x in out.stdout.split()), strict=True))


def test_no_softsim_module_imports_torch():
    modules = [m.name for m in pkgutil.walk_packages(softsim.__path__, "softsim.") if not m.ispkg]
    assert {"softsim.solver", "softsim.integrator", "softsim.closed_loop"} <= set(modules)
    loaded = _loaded_after(modules, ["torch", "warp"])
    assert loaded == {"torch": False, "warp": True}  # warp: the probe sees imports


def test_settings_and_the_command_line_pieces_load_no_warp():
    loaded = _loaded_after(["softsim.settings", "softsim.cli", "softsim.cable"], ["warp"])
    assert loaded == {"warp": False}
