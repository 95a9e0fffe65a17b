"""Fast kernels against their references: the fused element kernel (one Jacobi SVD) against
the separate force and Hessian kernels (``wp.svd3``), the C++ band factor and solve against
the Warp ones, and the CUDA factor and solve (on a GPU, and their source on the host with
the warp emulated: ``cuda_on_host``) against the Warp ones, and the cable length kernel
against numpy. One file: the twins are checked on the same bent fingers and assembled step
matrices (the module's fixtures), and docs/simulator.md (Fast twins) points here."""

import dataclasses

import numpy as np
import pytest
import warp as wp
from cuda_on_host import COMPILER, warp_snippet
from reference_kernels import (
    add_element_hessians,
    corotated_element_forces,
    corotated_element_hessian,
    unpack_interleaved,
)

from softsim import banded, elements, integrator, kernels
from softsim.cable import MAX_PULL, cable_length
from softsim.mesh import finger_mesh
from softsim.solver import FingerSimulator, SimConfig

E = np.array([4e5, 1.2e6, 8e5])
NU = np.array([0.3, 0.49, 0.45])


@pytest.fixture(autouse=True)
def _cpu_by_default():
    """Arrays and launches that name no device stay on the CPU (Warp's default device is a
    GPU where there is one: CPU arrays launched there are an illegal memory access). The
    CUDA tests name their device."""
    with wp.ScopedDevice("cpu"):
        yield


@pytest.fixture(scope="module")
def sim():
    """The whole finger (the kernels' references number its dofs 3 f + axis)."""
    return FingerSimulator(finger_mesh(resolution=1), SimConfig(mirror=False), device="cpu")


@pytest.fixture(scope="module")
def bent(sim):
    """Three bending fingers: displacements u, u_prev [B * V] (float64 m) two frames apart."""
    t = np.arange(5) / 8.0
    pull = MAX_PULL * np.array([0.6, 1.0, 0.8])[:, None] * np.sin(np.pi * t / 0.75)[None]
    res = sim.run(E, NU, pull, record_vertices=True)
    u = res.vertices[:, -1].astype(np.float64) - sim.mesh.vertices
    u_prev = res.vertices[:, -3].astype(np.float64) - sim.mesh.vertices
    assert np.abs(u).max() > 0.02  # really bent
    return u.reshape(-1, 3), u_prev.reshape(-1, 3)


def _state(sim, u, u_prev):
    st = sim.integrator.new_state(len(E))
    sim.integrator.load_materials(
        st, [sim.settings.material(a, b) for a, b in zip(E, NU, strict=True)]
    )
    st.u.assign(wp.array(u, dtype=wp.vec3d))
    st.u_ref.assign(wp.array(u_prev, dtype=wp.vec3d))
    return st


@pytest.mark.parametrize("damping", [0.0, 0.1 / (2 / 3 / 32)])
def test_fused_element_kernel_matches_separate_kernels(sim, bent, damping):
    w, b = sim.model.arrays, len(E)
    nv, ne, n, bw = sim.mesh.num_vertices, sim.mesh.num_tets, 3 * sim.num_free, sim.bandwidth
    st = _state(sim, *bent)
    force, band, _ = _element_outputs(sim, st, damping, sim.mesh.num_tets, native=False)
    inverted = st.inverted.numpy()
    ref_force = wp.zeros(b * ne * 4, dtype=wp.vec3d)
    ref_inverted = wp.zeros(b, dtype=wp.int32)
    wp.launch(
        corotated_element_forces,
        dim=b * ne,
        inputs=[
            st.u, st.u_ref, w.tets, w.dm_inv, w.vol, st.mu, st.lam,
            damping, ne, nv,
        ],
        outputs=[ref_force, ref_inverted],
    )  # fmt: skip
    hessian = wp.zeros(b * ne * 144, dtype=wp.float64)
    wp.launch(
        corotated_element_hessian,
        dim=b * ne,
        inputs=[
            st.u, w.tets, w.dm_inv, w.vol, st.mu, st.lam, damping, ne, nv,
        ],
        outputs=[hessian],
    )  # fmt: skip
    ref_band = wp.zeros(b * n * (bw + 1), dtype=wp.float64)
    wp.launch(
        add_element_hessians,
        dim=b * ne,
        inputs=[hessian, w.tets, w.free_index, ne, n, bw],
        outputs=[ref_band],
    )
    ref_force = _vertex_sums(sim, ref_force, ne)
    ref_band = ref_band.numpy().reshape(b, n, bw + 1)
    assert np.abs(ref_force).max() > 1e-3 and np.abs(ref_band).max() > 1.0  # not trivial
    np.testing.assert_allclose(force, ref_force, rtol=0, atol=1e-12 * np.abs(ref_force).max())
    np.testing.assert_allclose(band, ref_band, rtol=0, atol=1e-12 * np.abs(ref_band).max())
    np.testing.assert_array_equal(inverted, ref_inverted.numpy())


def _system(sim, bent, tension=3.0):
    """The full step matrix (elements, mass, cable with ``tension`` N) [B, n, bw + 1]."""
    st = _state(sim, *bent)
    w, m, b = sim.model.arrays, sim.mesh, len(E)
    nv, n, bw = m.num_vertices, 3 * sim.num_free, sim.bandwidth
    _element_outputs(sim, st, 4.8, m.num_tets, native=False)
    st.tension.fill_(tension)
    wp.launch(
        kernels.cable_length_kernel,
        dim=b,
        inputs=[
            st.u, w.rest, w.tets, w.cable_tets, w.cable_bary,
            wp.vec3d(*m.cable_exit), len(m.cable_tets), nv,
        ],
        outputs=[st.length, st.point_grad, st.points],
    )  # fmt: skip
    one = wp.clone(st.band)
    wp.launch(
        banded.add_diagonal,
        dim=b * n,
        inputs=[w.mass_dofs, 2304.0, n, bw, 1, _all(b)],
        outputs=[one],
    )
    wp.launch(  # 7 entries per thread: whole and partial chunks give the same band
        banded.add_diagonal,
        dim=b * (-(-n // 7)),
        inputs=[w.mass_dofs, 2304.0, n, bw, 7, _all(b)],
        outputs=[st.band],
    )
    np.testing.assert_array_equal(st.band.numpy(), one.numpy())
    before = st.band.numpy().copy()
    wp.launch(
        banded.add_cable_stiffness,
        dim=b,
        inputs=[
            st.points, wp.vec3d(*m.cable_exit), st.tension, w.tets, w.cable_tets,
            w.cable_bary, w.dofs, len(m.cable_tets), n, bw, _all(b),
        ],
        outputs=[st.band],
    )  # fmt: skip
    band = st.band.numpy().reshape(b, n, bw + 1)
    assert not np.array_equal(before, band.ravel())  # the cable added something
    return band


def test_envelope_holds_every_coupling(sim, bent):
    """Entries left of ``row_start`` are zero in the assembled matrix (so in its factor), and
    the envelope is much narrower than the band (what the factor's cost is cut by)."""
    band = _system(sim, bent)
    n, bw = band.shape[1:]
    bw -= 1
    start = sim.model.row_start
    p = np.arange(n)
    assert np.all(start <= p) and np.all(start >= p - bw)
    outside = (np.arange(bw + 1)[None, :] > (p - start)[:, None]) & (
        np.arange(bw + 1)[None, :] <= p[:, None]
    )
    assert outside.sum() > 0.3 * n * (bw + 1)
    assert np.all(band[:, outside] == 0.0)
    # and it is tight: every row's first entry is a real coupling
    first = band[:, p, p - start]
    assert np.all(first != 0.0)


def _factor(kernel, band, sim):
    b, n, w = band.shape
    arr = wp.array(band.ravel(), dtype=wp.float64)
    failed = wp.zeros(b, dtype=wp.int32)
    wp.launch(kernel, dim=b, inputs=[n, w - 1, sim.model.arrays.row_start, _all(b)],
              outputs=[arr, failed])  # fmt: skip
    return arr, failed.numpy()


def _all(b, device=None):
    """Every one of ``b`` fingers active (the kernels' ``active`` flags)."""
    return wp.ones(b, dtype=wp.int32, device=device)


def _list(fingers):
    """``fingers`` as the C++ factor's list and count."""
    ids = np.asarray(fingers, dtype=np.int32)
    return wp.array(ids, dtype=wp.int32), wp.array([len(ids)], dtype=wp.int32)


def _factor_cpu(band, sim, fingers=None):
    """The eight-finger C++ factor of ``band`` [B, n, w] (of the listed ``fingers``, default
    all) -> (L [ceil(B / 8) * 8 * n * w] interleaved, failed [B])."""
    b, n, w = band.shape
    arr = wp.array(band.ravel(), dtype=wp.float64)
    l8 = wp.zeros(-(-b // 8) * 8 * n * w, dtype=wp.float64)
    failed = wp.zeros(b, dtype=wp.int32)
    ids, count = _list(np.arange(b) if fingers is None else fingers)
    wp.launch(banded.band_cholesky_cpu, dim=-(-b // 8),
              inputs=[n, w - 1, sim.model.arrays.row_start, ids, count, arr],
              outputs=[l8, failed])  # fmt: skip
    np.testing.assert_array_equal(arr.numpy(), band.ravel())  # the band is only read
    return l8, failed.numpy()


@pytest.mark.parametrize("fingers", [1, 3, 8, 13])  # 2-, 4-, 8-lane groups, 8 + 5
def test_native_factor_and_solve_match_warp(sim, bent, fingers):
    """The C++ factor and solve, eight fingers per thread, against the one-finger-per-thread
    Warp kernels; the fingers differ (the three bent systems, scaled), so a mix-up of lanes
    shows."""
    base = _system(sim, bent)
    band = np.concatenate([base * (1.0 + 0.1 * k) for k in range(-(-fingers // 3))])[:fingers]
    b, n, w = band.shape
    ref, ref_failed = _factor(banded.band_cholesky, band, sim)
    l8, nat_failed = _factor_cpu(band, sim)
    assert not ref_failed.any() and not nat_failed.any()
    lr = ref.numpy().reshape(b, n, w)
    ln = unpack_interleaved(l8, b, n, w - 1)
    np.testing.assert_allclose(ln, lr, rtol=0, atol=1e-10 * np.abs(lr).max())
    # L L^T reproduces the matrix (the reference is right, not merely equal)
    lower = np.zeros((n, n))
    full = np.zeros((n, n))
    for d in range(w):
        idx = np.arange(d, n)
        lower[idx, idx - d] = ln[-1, idx, d]
        full[idx, idx - d] = band[-1, idx, d]
    full = full + np.tril(full, -1).T
    np.testing.assert_allclose(lower @ lower.T, full, rtol=0, atol=1e-10 * np.abs(full).max())
    rng = np.random.default_rng(3)
    rhs = rng.standard_normal((b, 2, n))
    z_ref = wp.array(rhs, dtype=wp.float64)
    z_nat = wp.array(rhs, dtype=wp.float64)
    start = sim.model.arrays.row_start
    wp.launch(banded.band_solve, dim=b * 2, inputs=[ref, n, w - 1, start, 2, _all(b)],
              outputs=[z_ref])  # fmt: skip
    wp.launch(banded.band_solve_cpu, dim=-(-b // 8), inputs=[l8, n, w - 1, start, *_list(range(b))],
              outputs=[z_nat])  # fmt: skip
    zr, zn = z_ref.numpy(), z_nat.numpy()
    np.testing.assert_allclose(zn, zr, rtol=0, atol=1e-10 * np.abs(zr).max())
    np.testing.assert_allclose(full @ zn[-1, 1], rhs[-1, 1], rtol=0, atol=1e-8 * np.abs(rhs).max())


def test_native_factor_and_solve_take_a_list_of_fingers(sim, bent):
    """Only the listed fingers, lane l of group g being ``fingers[8 g + l]`` (how the Newton
    iterations after a step's first run the fingers still iterating): the same L and
    solutions bit for bit as in the full batch, whatever the group; the others untouched."""
    band = _system(sim, bent)
    b, n, w = band.shape
    full, _ = _factor_cpu(band, sim)
    band[1, 100, 0] = -1.0  # finger 1 is indefinite but not listed: not flagged
    part, failed = _factor_cpu(band, sim, fingers=[2, 0])
    np.testing.assert_array_equal(failed, [0, 0, 0])
    lf = unpack_interleaved(full, b, n, w - 1)
    lp = unpack_interleaved(part, 2, n, w - 1)
    np.testing.assert_array_equal(lp, lf[[2, 0]])
    rhs = np.random.default_rng(5).standard_normal((b, 2, n))
    start = sim.model.arrays.row_start
    z_full = wp.array(rhs, dtype=wp.float64)
    z_part = wp.array(rhs, dtype=wp.float64)
    wp.launch(banded.band_solve_cpu, dim=1, inputs=[full, n, w - 1, start, *_list(range(b))],
              outputs=[z_full])  # fmt: skip
    wp.launch(banded.band_solve_cpu, dim=1, inputs=[part, n, w - 1, start, *_list([2, 0])],
              outputs=[z_part])  # fmt: skip
    zf, zp = z_full.numpy(), z_part.numpy()
    np.testing.assert_array_equal(zp[[0, 2]], zf[[0, 2]])
    np.testing.assert_array_equal(zp[1], rhs[1])
    # an empty list does nothing
    none, failed = _factor_cpu(band, sim, fingers=[])
    assert not failed.any() and not none.numpy().any()


def test_native_factor_flags_an_indefinite_matrix(sim, bent):
    band = _system(sim, bent)
    band[1, 100, 0] = -1.0  # a negative pivot in finger 1 only
    _, failed = _factor(banded.band_cholesky, band, sim)
    np.testing.assert_array_equal(failed, [0, 1, 0])
    _, failed = _factor_cpu(band, sim)
    np.testing.assert_array_equal(failed, [0, 1, 0])
    # the spare lanes of a part group repeat finger 0, never flagged: flag finger 0 alone
    band = _system(sim, bent)
    band[0, 100, 0] = -1.0
    _, failed = _factor_cpu(band, sim)
    np.testing.assert_array_equal(failed, [1, 0, 0])


def test_band_solvers_give_the_same_trajectories():
    mesh = finger_mesh(resolution=1)
    t = np.arange(4) / 8.0
    cable = MAX_PULL * np.stack([np.sin(np.pi * t), 0.5 * t])
    runs = [
        FingerSimulator(mesh, SimConfig(cpu_threads=1), band_solver=k).run(E[:2], NU[:2], cable)
        for k in ("warp", "native")
    ]
    np.testing.assert_allclose(runs[1].keypoints, runs[0].keypoints, rtol=0, atol=1e-7)
    np.testing.assert_allclose(runs[1].tension, runs[0].tension, rtol=1e-6, atol=1e-7)
    assert np.abs(runs[0].keypoints[:, -1] - runs[0].keypoints[:, 0]).max() > 5e-3


_FACTOR_CUDA_PARAMS = [
    ("n", "int"), ("bw", "int"), ("row_start", "i32*"), ("band", "f64*"), ("lcol", "f64*"),
    ("inv_diag", "f64*"), ("failed", "i32*"), ("b", "int"),
]  # fmt: skip
_SOLVE_CUDA_PARAMS = [
    ("n", "int"), ("bw", "int"), ("band", "f64*"), ("lcol", "f64*"), ("inv_diag", "f64*"),
    ("rhs", "f64*"), ("b", "int"),
]  # fmt: skip


def _check_cuda_factor(lr, ln, lc, inv):
    """The CUDA factor's outputs ``ln`` (the band), ``lc`` (column-major copy) [B, n, w] and
    ``inv`` [B, n] against the reference factor ``lr`` [B, n, w]."""
    n, w = lr.shape[1:]
    np.testing.assert_allclose(ln, lr, rtol=0, atol=1e-10 * np.abs(lr).max())
    p = np.arange(n)
    for d in range(w):  # lcol[w q + (p - q)] = L[p, q]
        q = p[d:] - d
        np.testing.assert_array_equal(lc[:, q, d], ln[:, p[d:], d])
    np.testing.assert_allclose(inv, 1.0 / ln[:, :, 0], rtol=1e-15)


@pytest.mark.skipif(COMPILER is None, reason="needs g++ for the host emulation of a warp")
def test_cuda_factor_and_solve_source_on_host(sim, bent, tmp_path):
    """The CUDA factor and solve's source run on the host, 32 threads as one warp with
    barrier shuffles (``cuda_on_host``), against the one-thread Warp kernels on the CPU:
    the same L, column-major copy, 1 / L[j, j] and solutions, and an indefinite finger
    flagged alone. So the CUDA kernels' logic is checked on machines without a GPU."""
    band = _system(sim, bent)[:2]
    b, n, w = band.shape
    ref, ref_failed = _factor(banded.band_cholesky, band, sim)
    assert not ref_failed.any()
    factor = warp_snippet(banded._CHOLESKY_CUDA, _FACTOR_CUDA_PARAMS, str(tmp_path / "factor"))
    start = sim.model.row_start.astype(np.int32)

    def run_factor(matrix):
        out = [matrix.ravel().copy(), np.zeros(matrix.size), np.zeros(b * n)]
        failed = np.zeros(b, dtype=np.int32)
        for f in range(b):
            factor(n, w - 1, start, out[0], out[1], out[2], failed, f)
        return out, failed

    (ln, lc, inv), failed = run_factor(band)
    assert not failed.any()
    lr = ref.numpy().reshape(b, n, w)
    _check_cuda_factor(lr, ln.reshape(b, n, w), lc.reshape(b, n, w), inv.reshape(b, n))
    rhs = np.random.default_rng(4).standard_normal((b, 2, n))
    z_ref = wp.array(rhs, dtype=wp.float64)
    starts = sim.model.arrays.row_start
    wp.launch(banded.band_solve, dim=b * 2, inputs=[ref, n, w - 1, starts, 2, _all(b)],
              outputs=[z_ref])  # fmt: skip
    solve = warp_snippet(banded._SOLVE_CUDA, _SOLVE_CUDA_PARAMS, str(tmp_path / "solve"))
    z = rhs.copy()
    for f in range(b):
        solve(n, w - 1, ln, lc, inv, z, f)
    zr = z_ref.numpy()
    np.testing.assert_allclose(z, zr, rtol=0, atol=1e-10 * np.abs(zr).max())
    band[1, 100, 0] = -1.0
    np.testing.assert_array_equal(run_factor(band)[1], [0, 1])


CUDA = wp.is_cuda_available()


@pytest.mark.skipif(not CUDA, reason="needs a CUDA device")
def test_cuda_factor_and_solve_match_warp(sim, bent):
    """The one-warp-per-finger CUDA factor and solve against the one-thread Warp kernels on
    the same device: the same L in the row-major band, its column-major copy, 1 / L[j, j],
    the same solutions; and an indefinite finger is flagged alone."""
    band = _system(sim, bent)
    b, n, w = band.shape
    start = wp.array(sim.model.row_start.astype(np.int32), dtype=wp.int32, device="cuda")
    ref = wp.array(band.ravel(), dtype=wp.float64, device="cuda")
    ref_failed = wp.zeros(b, dtype=wp.int32, device="cuda")
    wp.launch(banded.band_cholesky, dim=b, inputs=[n, w - 1, start, _all(b, "cuda")],
              outputs=[ref, ref_failed], device="cuda")  # fmt: skip
    arr = wp.array(band.ravel(), dtype=wp.float64, device="cuda")
    lcol = wp.zeros(band.size, dtype=wp.float64, device="cuda")
    inv = wp.zeros(b * n, dtype=wp.float64, device="cuda")
    failed = wp.zeros(b, dtype=wp.int32, device="cuda")
    wp.launch(banded.band_cholesky_cuda, dim=b * 32, inputs=[n, w - 1, start, _all(b, "cuda")],
              outputs=[arr, lcol, inv, failed], device="cuda")  # fmt: skip
    assert not ref_failed.numpy().any() and not failed.numpy().any()
    lr, ln = ref.numpy().reshape(b, n, w), arr.numpy().reshape(b, n, w)
    _check_cuda_factor(lr, ln, lcol.numpy().reshape(b, n, w), inv.numpy().reshape(b, n))
    rhs = np.random.default_rng(4).standard_normal((b, 2, n))
    z_ref = wp.array(rhs, dtype=wp.float64, device="cuda")
    z = wp.array(rhs, dtype=wp.float64, device="cuda")
    wp.launch(banded.band_solve, dim=b * 2, inputs=[ref, n, w - 1, start, 2, _all(b, "cuda")],
              outputs=[z_ref], device="cuda")  # fmt: skip
    wp.launch(banded.band_solve_cuda, dim=b * 32,
              inputs=[arr, lcol, inv, n, w - 1, _all(b, "cuda")], outputs=[z],
              device="cuda")  # fmt: skip
    zr = z_ref.numpy()
    np.testing.assert_allclose(z.numpy(), zr, rtol=0, atol=1e-10 * np.abs(zr).max())
    band[1, 100, 0] = -1.0
    arr = wp.array(band.ravel(), dtype=wp.float64, device="cuda")
    failed.zero_()
    wp.launch(banded.band_cholesky_cuda, dim=b * 32, inputs=[n, w - 1, start, _all(b, "cuda")],
              outputs=[arr, lcol, inv, failed], device="cuda")  # fmt: skip
    np.testing.assert_array_equal(failed.numpy(), [0, 1, 0])


@pytest.mark.skipif(not CUDA, reason="needs a CUDA device")
def test_cuda_band_solvers_give_the_cpu_trajectories():
    mesh = finger_mesh(resolution=1)
    t = np.arange(4) / 8.0
    cable = MAX_PULL * np.stack([np.sin(np.pi * t), 0.5 * t])
    cpu = FingerSimulator(mesh, SimConfig(cpu_threads=1)).run(E[:2], NU[:2], cable)
    assert FingerSimulator(mesh, device="cuda").band_solver == "native"  # the default there
    for k in ("native", "warp"):
        gpu = FingerSimulator(mesh, device="cuda", band_solver=k)
        assert gpu.band_solver == k
        res = gpu.run(E[:2], NU[:2], cable)
        np.testing.assert_allclose(res.keypoints, cpu.keypoints, rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.tension, cpu.tension, rtol=1e-6, atol=1e-7)


@wp.kernel
def _svd(f: wp.array(dtype=wp.mat33d), u: wp.array(dtype=wp.mat33d),
         s: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.mat33d)):  # fmt: skip
    i = wp.tid()
    a, b, c = elements.jacobi_svd3(f[i])
    u[i] = a
    s[i] = b
    v[i] = c


def _rotations(rng, k):
    q, r = np.linalg.qr(rng.standard_normal((k, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    return q * np.sign(np.linalg.det(q))[:, None, None]


def test_jacobi_svd_is_an_svd_with_rotations():
    """Near rotations (the fingers' case), large stretches, exactly repeated singular values,
    an inverted and a rank-deficient F: U diag(s) V^T = F, U and V rotations, and s agrees
    with numpy's singular values (up to the sign of the smallest one when det F < 0)."""
    rng = np.random.default_rng(11)
    k = 64
    stretch = np.concatenate(
        [
            1.0 + 1e-3 * rng.standard_normal((k, 3)),
            rng.uniform(0.3, 3.0, (k, 3)),
            np.ones((4, 3)),
            [[1.0, 1.0, 2.0], [0.5, 2.0, 2.0], [1.0, 1.0, -0.5], [1.0, 1.0, 0.0]],
        ]
    )
    n = len(stretch)
    f = _rotations(rng, n) @ (stretch[:, :, None] * _rotations(rng, n))
    f[2 * k] = np.eye(3)
    arrs = [wp.array(f, dtype=wp.mat33d), wp.zeros(n, dtype=wp.mat33d)]
    arrs += [wp.zeros(n, dtype=wp.vec3d), wp.zeros(n, dtype=wp.mat33d)]
    wp.launch(_svd, dim=n, inputs=[arrs[0]], outputs=arrs[1:])
    u, s, v = (a.numpy() for a in arrs[1:])
    recon = u @ (s[:, :, None] * np.swapaxes(v, 1, 2))
    np.testing.assert_allclose(recon, f, rtol=0, atol=1e-13 * 3)
    eye = np.broadcast_to(np.eye(3), f.shape)
    for q in (u, v):
        np.testing.assert_allclose(q @ np.swapaxes(q, 1, 2), eye, rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.linalg.det(q), 1.0, rtol=0, atol=1e-13)
    ref = np.linalg.svd(f, compute_uv=False)
    got = np.sort(np.abs(s), axis=1)[:, ::-1]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * 3)
    assert s[-2].min() < 0 and s[:-2].min() > 0  # det F < 0 shows in the sign


def test_cpu_chunks_give_the_unchunked_result(sim):
    """run splits a CPU batch into chunks of cpu_chunk fingers (over threads); each finger's
    trajectory is the one of the whole batch simulated at once, bit for bit."""
    rng = np.random.default_rng(5)
    b = sim.cpu_chunk + 3
    e, nu = rng.uniform(3e5, 1.2e6, b), rng.uniform(0.3, 0.49, b)
    cable = rng.uniform(0, MAX_PULL / 2, (b, 2))
    steps = sim.settings.substeps  # the whole batch at once, at one step count
    whole = sim._run(sim.materials(e, nu), cable, 8.0, steps, False, np.arange(b))
    for threads in (1, 2):
        fixed = dataclasses.replace(sim.settings, cpu_threads=threads, pull_per_step=0.0)
        chunked = FingerSimulator(sim.mesh, fixed, band_solver=sim.band_solver)
        assert chunked.cpu_chunk < b
        res = chunked.run(e, nu, cable)
        np.testing.assert_array_equal(res.keypoints, whole.keypoints)
        np.testing.assert_array_equal(res.tension, whole.tension)


def test_band_solver_validation(monkeypatch):
    mesh = finger_mesh(resolution=1)
    with pytest.raises(ValueError, match="band_solver"):
        FingerSimulator(mesh, band_solver="lapack")
    # a mesh whose right-hand sides would not fit the CPU kernels' stack: "auto" takes the
    # Warp kernels, "native" is refused with the limit
    free, per = FingerSimulator(mesh).num_free, integrator._CPU_STACK_PER_VERTEX
    monkeypatch.setattr(integrator, "_CPU_STACK_BYTES", per * (free - 1))
    assert FingerSimulator(mesh).band_solver == "warp"
    with pytest.raises(ValueError, match=r"at most \d+ free vertices; this mesh has"):
        FingerSimulator(mesh, band_solver="native")
    monkeypatch.setattr(integrator, "_CPU_STACK_BYTES", per * free)
    assert FingerSimulator(mesh).band_solver == "native"


def _vertex_sums(sim, corner_forces, num_tets):
    """The first ``num_tets`` tets' corner forces (a Warp array [B * num_tets * 4]) summed
    at their vertices, tet by tet: [B, V, 3]."""
    f = corner_forces.numpy().reshape(len(E), 4 * num_tets, 3)
    summed = np.zeros((len(E), sim.mesh.num_vertices, 3))
    for b in range(len(E)):
        np.add.at(summed[b], sim.mesh.tets[:num_tets].ravel(), f[b])
    return summed


def _element_outputs(sim, st, damping, num_tets, native, cpu_kernel=None):
    """(each vertex's summed elastic force [B, V, 3], band, inverted) over the first
    ``num_tets`` from the C++ element kernel (``native``, which sums them itself) or the
    Warp-language fused kernel (the reference; its corners' forces summed here)."""
    w, b = sim.model.arrays, len(E)
    nv, n, bw = sim.mesh.num_vertices, 3 * sim.num_free, sim.bandwidth
    forces = wp.zeros(b * (nv if native else 4 * num_tets), dtype=wp.vec3d)
    st.band.zero_()
    st.inverted.zero_()
    chunks = -(-num_tets // elements.ELEMENT_LANES)
    wp.launch(
        (cpu_kernel or elements.corotated_element_system_cpu)
        if native
        else elements.corotated_element_system,
        dim=b * chunks if native else b * num_tets,
        inputs=[
            st.u, st.u_ref, w.tets, w.dm_inv, w.vol, st.mu, st.lam,
            damping, *((sim.model.band_slots,) if native else (w.free_index, w.dofs)), num_tets,
            nv, n, bw,
            _all(b),
        ],
        outputs=[forces, st.inverted, st.band],
    )  # fmt: skip
    summed = forces.numpy().reshape(b, nv, 3) if native else _vertex_sums(sim, forces, num_tets)
    return (  # copies: on the CPU .numpy() is a view of the state's arrays
        summed.copy(),
        st.band.numpy().reshape(b, n, bw + 1).copy(),
        st.inverted.numpy().copy(),
    )


def _assert_same_system(got, ref):
    force, band, inverted = got
    ref_force, ref_band, ref_inverted = ref
    assert np.abs(ref_force).max() > 1e-3 and np.abs(ref_band).max() > 1.0  # not trivial
    np.testing.assert_allclose(force, ref_force, rtol=0, atol=1e-12 * np.abs(ref_force).max())
    np.testing.assert_allclose(band, ref_band, rtol=0, atol=1e-12 * np.abs(ref_band).max())
    np.testing.assert_array_equal(inverted, ref_inverted)


@pytest.mark.parametrize("damping", [0.0, 0.1 / (2 / 3 / 32)])
def test_native_element_kernel_matches_warp(sim, bent, damping):
    """The C++ element kernel (8 tets per thread; with fused multiply-adds and without)
    against the Warp fused kernel on bent fingers, over all tets and over a count that
    leaves a partly filled last chunk."""
    ne = sim.mesh.num_tets
    st = _state(sim, *bent)
    for num_tets in (ne, ne - 3):
        assert num_tets % elements.ELEMENT_LANES != 0 or num_tets == ne
        ref = _element_outputs(sim, st, damping, num_tets, native=False)
        _assert_same_system(_element_outputs(sim, st, damping, num_tets, native=True), ref)
        unfused = elements.corotated_element_system_cpu_unfused  # fused_multiply_add=False
        got = _element_outputs(sim, st, damping, num_tets, native=True, cpu_kernel=unfused)
        _assert_same_system(got, ref)


def test_native_element_kernel_matches_warp_on_degenerate_tets(sim, bent):
    """An inverted tet (finger 1) and one collapsed onto a line (finger 2, the rank-deficient
    F whose SVD falls back to ``wp::svd3``) give the Warp kernel's forces, band and flags."""
    m = sim.mesh
    u, u_prev = (a.copy().reshape(len(E), m.num_vertices, 3) for a in bent)
    tets = m.tets
    pick = np.flatnonzero(~m.fixed[tets].any(axis=1))  # tets away from the clamped base
    t_inv, t_line = tets[pick[40]], tets[pick[200]]
    x = m.vertices + u
    # finger 1: mirror corner 3 through the plane of corners 0, 1, 2
    p0, p1, p2, p3 = x[1, t_inv]
    nrm = np.cross(p1 - p0, p2 - p0)
    nrm /= np.linalg.norm(nrm)
    u[1, t_inv[3]] -= 2.0 * np.dot(p3 - p0, nrm) * nrm
    # finger 2: the tet squashed onto a line, F = d e_x^T (rank 1, its large singular value
    # in the first column, which is what the Gram-Schmidt step cannot handle)
    d = np.array([0.3, -0.9, 0.5])
    for k in (1, 2, 3):
        rest_edge = m.vertices[t_line[k]] - m.vertices[t_line[0]]
        u[2, t_line[k]] = x[2, t_line[0]] + rest_edge[0] * d - m.vertices[t_line[k]]
    st = _state(sim, u.reshape(-1, 3), u_prev.reshape(-1, 3))
    ref = _element_outputs(sim, st, 4.8, m.num_tets, native=False)
    np.testing.assert_array_equal(ref[2], [0, 1, 1])
    _assert_same_system(_element_outputs(sim, st, 4.8, m.num_tets, native=True), ref)


def test_element_kernels_give_the_same_trajectories():
    """Static equilibrium (float64) to 1e-10 m and dynamic keypoints to float32 rounding with
    the C++ element kernel and with the Warp one."""
    mesh = finger_mesh(resolution=1)
    t = np.arange(4) / 8.0
    cable = MAX_PULL * np.stack([np.sin(np.pi * t), 0.5 * t])
    sims = [
        FingerSimulator(mesh, SimConfig(cpu_threads=1), element_kernel=k)
        for k in ("warp", "native")
    ]
    assert [s.element_kernel for s in sims] == ["warp", "native"]
    rest = [s.static_equilibrium(E[:2], NU[:2]) for s in sims]
    np.testing.assert_allclose(rest[1], rest[0], rtol=0, atol=1e-10)
    runs = [s.run(E[:2], NU[:2], cable) for s in sims]
    np.testing.assert_allclose(runs[1].keypoints, runs[0].keypoints, rtol=0, atol=1e-10)
    np.testing.assert_allclose(runs[1].tension, runs[0].tension, rtol=1e-6, atol=1e-10)
    assert np.abs(runs[0].keypoints[:, -1] - runs[0].keypoints[:, 0]).max() > 5e-3


def test_element_kernel_validation():
    mesh = finger_mesh(resolution=1)
    with pytest.raises(ValueError, match="element_kernel"):
        FingerSimulator(mesh, element_kernel="avx")
    assert FingerSimulator(mesh).element_kernel == "native"


def test_element_band_slots(sim):
    """Each tet's 90 slots: 78 lower-half entries of distinct band offsets (fewer at the
    clamped base), nothing from a fixed corner; bad arguments are named."""
    m, bw = sim.mesh, sim.bandwidth
    free = sim.model.arrays.free_index.numpy()
    slots = elements.element_band_slots(m.tets, free, bw)
    assert slots.shape == (m.num_tets, 90) and slots.dtype == np.int32
    used = slots >= 0
    interior = ~m.fixed[m.tets].any(axis=1)
    assert np.all(used[interior].sum(axis=1) == 78)
    assert np.all(used[~interior].sum(axis=1) < 78)
    for row in slots:
        vals = row[row >= 0]
        assert len(np.unique(vals)) == len(vals)
    assert slots.max() < 3 * sim.num_free * (bw + 1)
    with pytest.raises(ValueError, match="tets"):
        elements.element_band_slots(m.tets[:, :3], free, bw)
    with pytest.raises(ValueError, match="bw"):
        elements.element_band_slots(m.tets, free, -1)


def test_cable_length_kernel_matches_numpy(sim, bent):
    """The kernel's cable length against ``softsim.cable.cable_length`` on bent fingers, and
    its dL/dp against central differences of that length in the cable points."""
    m, b = sim.mesh, len(E)
    st = _state(sim, *bent)
    sim.integrator.cable_length(st)
    positions = m.vertices + bent[0].reshape(b, m.num_vertices, 3)
    length = cable_length(m, positions)
    assert np.all(length > 0.08) and np.ptp(length) > 1e-3  # 99 mm at rest, pulled shorter
    np.testing.assert_allclose(st.length.numpy(), length, rtol=0, atol=1e-12)
    points = m.cable_points(positions)  # [B, C, 3]
    np.testing.assert_allclose(st.points.numpy().reshape(points.shape), points, atol=1e-12)

    def polyline(p):
        exit_ = np.broadcast_to(m.cable_exit, (b, 1, 3))
        return np.linalg.norm(np.diff(np.concatenate([exit_, p], 1), axis=1), axis=-1).sum(-1)

    grad = st.point_grad.numpy().reshape(points.shape)
    eps = 1e-7
    for i in (0, points.shape[1] // 2, points.shape[1] - 1):
        for k in range(3):
            hi, lo = points.copy(), points.copy()
            hi[:, i, k] += eps
            lo[:, i, k] -= eps
            numeric = (polyline(hi) - polyline(lo)) / (2 * eps)
            np.testing.assert_allclose(grad[:, i, k], numeric, rtol=0, atol=1e-6)
