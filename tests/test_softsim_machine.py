"""softsim.machine.cpu_model: the CPU's model name for benchmarks and reports."""

import platform

from softsim import machine
from softsim.machine import cpu_model

X86 = """processor\t: 0
vendor_id\t: AuthenticAMD
model\t\t: 1
model name\t: AMD EPYC 7B13 64-Core Processor
flags\t\t: fpu avx2

processor\t: 1
model name\t: AMD EPYC 7B13 64-Core Processor
"""

ARM = """processor\t: 0
BogoMIPS\t: 48.00
CPU part\t: 0xd0c

Hardware\t: BCM2835
Model\t\t: Raspberry Pi 4 Model B Rev 1.4
"""


def test_model_name_from_cpuinfo(tmp_path):
    (tmp_path / "x86").write_text(X86)
    assert cpu_model(tmp_path / "x86") == "AMD EPYC 7B13 64-Core Processor"
    # no "model name": the board's Model comes before Hardware
    (tmp_path / "arm").write_text(ARM)
    assert cpu_model(tmp_path / "arm") == "Raspberry Pi 4 Model B Rev 1.4"


def test_without_cpuinfo_falls_back_to_the_platform(tmp_path, monkeypatch):
    monkeypatch.setattr(machine.platform, "system", lambda: "Linux")
    monkeypatch.setattr(machine.platform, "processor", lambda: "")
    monkeypatch.setattr(machine.platform, "machine", lambda: "x86_64")
    assert cpu_model(tmp_path / "missing") == "x86_64"
    (tmp_path / "empty").write_text("processor\t: 0\nmodel name\t:\n")
    assert cpu_model(tmp_path / "empty") == "x86_64"  # a blank value names nothing
    monkeypatch.setattr(machine.platform, "processor", lambda: "Intel64 Family 6")
    assert cpu_model(tmp_path / "missing") == "Intel64 Family 6"


def test_this_machine_has_a_name():
    name = cpu_model()
    assert name and name.strip() == name
    if platform.system() == "Linux" and "model name" in open("/proc/cpuinfo").read():
        assert name != platform.machine()
