"""Material parameters: Lame conversion and validation."""

import math

import pytest

from softsim.material import Material, lame_parameters


def test_lame_conversion():
    mu, lam = lame_parameters(6e5, 0.45)
    assert mu == pytest.approx(6e5 / 2.9)
    assert lam == pytest.approx(6e5 * 0.45 / (1.45 * 0.1))
    # back to E and nu
    e = mu * (3 * lam + 2 * mu) / (lam + mu)
    nu = lam / (2 * (lam + mu))
    assert e == pytest.approx(6e5) and nu == pytest.approx(0.45)


def test_material_defaults_and_wave_speed():
    m = Material(6e5, 0.45)
    assert m.density == 1070.0 and m.rayleigh_mass == 0.1 and m.rayleigh_stiffness == 0.1
    mu, lam = m.lame
    assert m.wave_speed() == pytest.approx(math.sqrt((lam + 2 * mu) / 1070.0))
    assert 40 < m.wave_speed() < 50  # the design notes' estimate, about 46 m/s


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"youngs_modulus": -1.0, "poisson_ratio": 0.3}, "youngs_modulus"),
        ({"youngs_modulus": 0.0, "poisson_ratio": 0.3}, "youngs_modulus"),
        ({"youngs_modulus": math.nan, "poisson_ratio": 0.3}, "youngs_modulus"),
        ({"youngs_modulus": 1e6, "poisson_ratio": 0.5}, "poisson_ratio"),
        ({"youngs_modulus": 1e6, "poisson_ratio": -1.0}, "poisson_ratio"),
        ({"youngs_modulus": 1e6, "poisson_ratio": 0.3, "density": 0.0}, "density"),
        ({"youngs_modulus": 1e6, "poisson_ratio": 0.3, "rayleigh_mass": -0.1}, "rayleigh_mass"),
        (
            {"youngs_modulus": 1e6, "poisson_ratio": 0.3, "rayleigh_stiffness": -1.0},
            "rayleigh_stiffness",
        ),
    ],
)
def test_material_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Material(**kwargs)


def test_material_type_errors():
    with pytest.raises(TypeError, match="youngs_modulus"):
        Material("1e6", 0.3)  # type: ignore[arg-type]
