"""Anny's fit body: the exported TorchScript body equals the installed anny; the on-device phenotype map
equals Anny's; pointer-jumping FK equals the per-joint chain; the GPU nearest-neighbour path equals the
k-d trees."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gaussians.avatars.anny_body import AnnyBody, export_fit_body
from gaussians.avatars.template_fit import _Nearest


@pytest.fixture(scope="module")
def bodies(tmp_path_factory):
    path = export_fit_body(tmp_path_factory.mktemp("body") / "anny_fit_body.pt")
    return AnnyBody("cpu"), AnnyBody("cpu", source=path), path


def test_exported_body_equals_anny(bodies):
    """Coefficients, full rest model and row slices at extreme and random phenotypes, exact in float64."""
    live, exported, _ = bodies
    assert exported.names == live.names and exported.parents == live.parents and exported.labels == live.labels
    np.testing.assert_array_equal(exported.faces, live.faces)
    np.testing.assert_array_equal(exported.visible, live.visible)
    rows = torch.as_tensor(np.sort(np.random.default_rng(0).choice(live.visible, 500, replace=False)))
    rng = np.random.default_rng(1)
    for values in [np.zeros(6), np.ones(6), np.full(6, 0.5), *rng.uniform(0, 1, (3, 6))]:
        ph = {k: torch.tensor(float(v), dtype=torch.float64) for k, v in zip(live.labels, values)}
        a, b = live.rest(live.phenotype_tensor(ph)), exported.rest(exported.phenotype_tensor(ph))
        for x, y in zip(a, b):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
        for x, y in zip(live.rest_rows(live.phenotype_tensor(ph), rows), exported.rest_rows(exported.phenotype_tensor(ph), rows)):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
        # the row slice is the full rest model's rows (up to the feet offset taken from the rows)
        v_rows, _ = live.rest_rows(live.phenotype_tensor(ph), rows)
        d = (a[0][rows] - v_rows).numpy()
        assert np.ptp(d, axis=0).max() < 1e-12


def test_exported_body_gradients_equal_anny(bodies):
    live, exported, _ = bodies
    rows = torch.as_tensor(live.visible[:300])
    grads = []
    for body in (live, exported):
        p = torch.full((6,), 0.3, dtype=torch.float64, requires_grad=True)
        v, h = body.rest_rows(body.phenotype_tensor({k: torch.sigmoid(p[i]) for i, k in enumerate(body.labels)}), rows)
        (v.square().sum() + h.sum()).backward()
        grads.append(p.grad)
    assert grads[0].abs().max() > 0
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-12, atol=1e-14)


def test_phenotype_map_equals_annys_in_value_and_gradient(bodies):
    """``PhenotypeMap`` (Anny's tables, evaluated on the fit's device) against Anny's own map, live and as
    exported: on the anchors (where the interpolation's one-sided gradients switch), outside the range
    (clamped) and at random points, in float64: values and gradients to rounding."""
    live, exported, _ = bodies
    assert live.phenotype_map is not None and exported.phenotype_map is not None
    anchors = sorted({a for f in live.phenotype_map.anchors.values() for a in f.tolist()})
    rng = np.random.default_rng(3)
    points = [np.full(6, a) for a in anchors] + [np.full(6, -0.2), np.full(6, 1.3)] + list(rng.uniform(0, 1, (8, 6)))
    w = torch.randn((1, len(live.maps.coefficients(torch.full((1, 6), 0.5, dtype=torch.float64))[0])),
                    generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    for x in points:
        out = []
        for f in (live.maps.coefficients, live.phenotype_map, exported.phenotype_map):
            ph = torch.tensor(x[None], dtype=torch.float64, requires_grad=True)
            c = f(ph)
            (c * w).sum().backward()
            out.append((c.detach(), ph.grad))
        for c, g in out[1:]:
            torch.testing.assert_close(c, out[0][0], rtol=1e-14, atol=1e-15)  # the product in another order
            torch.testing.assert_close(g, out[0][1], rtol=1e-12, atol=1e-14)  # the backward sums in another order
    assert any(o[1].abs().max() > 0 for o in out)
    # an export without the tables (older files) falls back to the traced map on the CPU: the same numbers
    ph = torch.tensor(points[-1][None], dtype=torch.float64)
    on_device = exported.coefficients(ph)
    exported.phenotype_map, saved = None, exported.phenotype_map
    try:
        torch.testing.assert_close(exported.coefficients(ph), on_device, rtol=1e-14, atol=1e-15)
    finally:
        exported.phenotype_map = saved


def test_pointer_jumping_fk_rounds():
    """Pointer jumping takes ceil(log2(depth)) rounds (a 10-deep chain 4, a star 1, one joint none), and
    its rounds compose each joint's whole chain: with addition standing in for the product, every joint
    ends with the sum of its ancestors' values and its own, on a random tree."""
    from gaussians.avatars.anny_body import _pointer_jumps

    assert len(_pointer_jumps([-1] + list(range(9)))) == 4
    assert len(_pointer_jumps([-1, 0, 0, 0])) == 1
    assert len(_pointer_jumps([-1])) == 0
    rng = np.random.default_rng(5)
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, 40)]
    values = rng.integers(1, 1000, len(parents))
    s = np.append(values, 0)  # the identity slot
    for ancestor in _pointer_jumps(parents):
        s = s[ancestor] + s
    chain = list(values)
    for j, p in enumerate(parents):
        while p >= 0:
            chain[j] += values[p]
            p = parents[p]
    np.testing.assert_array_equal(s[:-1], chain)


def test_lbs_and_fk_equal_the_per_bone_reference_values_and_gradients(bodies):
    """``posed`` (a dense (V, J) weight matmul) and ``skinning`` (batched local transforms, pointer-jumping
    FK) against Anny's sparse weights gathered per vertex and FK built joint by joint: the same values
    and gradients."""
    from gaussians.avatars.template_fit import _rotvec_to_matrix

    body = bodies[0]
    g = torch.Generator().manual_seed(0)
    J = len(body.names)
    rot = _rotvec_to_matrix(torch, 0.4 * torch.randn(J, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    heads = torch.randn(J, 3, generator=g, dtype=torch.float64, requires_grad=True)
    rows = torch.as_tensor(body.visible[::7])
    v, n = (torch.randn(len(rows), 3, generator=g, dtype=torch.float64) for _ in range(2))

    def reference():
        s = []
        for j, p in enumerate(body.parents):
            local = torch.eye(4, dtype=torch.float64).index_put((torch.arange(3)[:, None], torch.arange(3)), rot[j])
            local = local.index_put((torch.arange(3), torch.tensor(3)), heads[j] - rot[j] @ heads[j])
            s.append(local if p < 0 else s[p] @ local)
        s = torch.stack(s)
        blended = torch.einsum("vk,vkab->vab", body.vw[rows], s[body.vidx[rows]])
        return s, (blended[:, :3, :3] @ v[:, :, None])[:, :, 0] + blended[:, :3, 3], (blended[:, :3, :3] @ n[:, :, None])[:, :, 0]

    s = body.skinning(heads, rot)
    ours = (s, *body.posed(v, s, rows, n))
    ref = reference()
    for a, b in zip(ours, ref):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-13)
    grads = [torch.autograd.grad(sum(x.square().sum() for x in out), (rot, heads)) for out in (ours, ref)]
    for a, b in zip(*grads):
        assert a.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_broken_body_files_are_one_error(bodies, tmp_path):
    _, _, path = bodies
    cut = tmp_path / "cut.pt"
    cut.write_bytes(path.read_bytes()[: 1 << 20])
    with pytest.raises(ValueError, match="cut.pt: not an exported Anny fit body"):
        AnnyBody("cpu", source=cut)
    with pytest.raises(ValueError, match="no such exported Anny body"):
        AnnyBody("cpu", source=tmp_path / "missing.pt")


def test_brute_force_nearest_equals_kd_tree():
    """The GPU path's exact brute force returns the k-d tree's indices (chunked, both directions)."""
    rng = np.random.default_rng(2)
    cover = rng.normal(size=(5000, 3))
    queries = torch.as_tensor(rng.normal(size=(3001, 3)))
    refs = torch.as_tensor(rng.normal(size=(4000, 3)))
    cpu = torch.device("cpu")
    tree, brute = _Nearest(torch, cpu, cover), _Nearest(torch, cpu, cover, chunk=700, brute=True)
    assert torch.equal(tree.to_moving(queries, refs), brute.to_moving(queries, refs))
    assert torch.equal(tree.to_coverage(queries), brute.to_coverage(queries))


def test_fit_steps_follow_the_cosine_schedule_as_lambda_lr(bodies):
    """``_Fitter.run`` sets each step's Adam rates itself (a captured CUDA graph reads them from device
    tensors); on the CPU its steps equal the plain loop with ``LambdaLR``, bit for bit."""
    from gaussians.avatars.anny import anny_rig
    from gaussians.avatars.template_fit import FitOptions, _Fitter, _Start, _tails

    body = bodies[0]
    with torch.no_grad():
        v0, h0, tails0, poses0 = body.rest(body.phenotype_tensor({}))
    rig0 = anny_rig(body.names, body.parents, poses0.numpy(), h0.numpy(), _tails(tails0, h0))
    rng = np.random.default_rng(6)
    points = v0.numpy()[rng.choice(body.visible, 800, replace=False)] + rng.normal(0, 0.01, (800, 3))
    fitter = _Fitter(body, points, points, rig0, FitOptions(device="cpu"), known_unit=True)
    iterations = 7
    for free in (False, True):
        ours, ref = fitter.params(_Start("a", 5.0)), fitter.params(_Start("a", 5.0))
        fitter.run(ours, iterations, free_phenotype=free, coarse=not free)
        keys = ["omega", "rot", "trans", "log_scale"] + (["phen"] if free else [])
        optim = torch.optim.Adam([{"params": [ref[k]], "lr": r} for k, r in zip(keys, [0.03, 0.01, 0.01, 0.005, 0.05])])
        sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda k: 0.2 + 0.4 * (1.0 + np.cos(np.pi * k / iterations)))
        mask = (fitter.coarse_free if not free else fitter.free)[:, None].double()
        for _ in range(iterations):
            optim.zero_grad()
            total, _ = fitter.loss(ref, free)
            total.backward()
            ref["omega"].grad *= mask
            optim.step()
            sched.step()
        for k in keys:
            assert not torch.equal(ours[k], fitter.params(_Start("a", 5.0))[k]) or k == "phen" and not free
            torch.testing.assert_close(ours[k], ref[k], rtol=0, atol=0)
