"""A real 3D Gaussian Splatting fit on CPU through geal_splat.rasterization (gsplat's API): 6 views of a
procedural textured object, Adam on means / quats / scales / opacities / SH (degree 1), gsplat-style
densification from meta["means2d"].grad, and camera pose refinement through the viewmats gradient from
a perturbed start. The held-out view must reach 25 dB and the pose error must shrink. 7-40 s on
one thread (by the machine's load) (benchmarks/fit_3dgs.py runs the same fit and reports its speed)."""
import torch

from geal_splat.fitting import FitConfig, fit_3dgs
from geal_splat.strategy import DensifyStrategy

HELD_OUT_PSNR_DB = 25.0  # measured 27.5 dB on the held-out camera (init 15.4 dB)


def test_fit_reaches_psnr_and_refines_poses():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        r = fit_3dgs(FitConfig())
    finally:
        torch.set_num_threads(threads)
    assert r["psnr_test"] > HELD_OUT_PSNR_DB, r["psnr_test"]
    assert r["psnr_test"] > r["psnr_test_init"] + 8.0
    # Pose refinement from the perturbed start: the rotation error and the reprojection error of the
    # object's surface (what the images see) shrink (measured 1.54 -> 0.69 deg, 0.91 -> 0.17 px). The
    # camera centre alone is weakly observable here (a sideways shift and a small turn move 64-pixel
    # views almost alike; 0.040 -> 0.035 with this seed, 0.038 -> 0.039 with seed 1): it must not be
    # driven away.
    assert r["rot_err"] < 0.8 * r["rot_err_init"], (r["rot_err_init"], r["rot_err"])
    assert r["reproj_err"] < 0.5 * r["reproj_err_init"], (r["reproj_err_init"], r["reproj_err"])
    assert r["trans_err"] < 1.25 * r["trans_err_init"], (r["trans_err_init"], r["trans_err"])
    # Densification ran: grown from 400 by clones and splits, and some pruned.
    assert r["cloned"] > 0 and r["split"] > 0 and r["pruned"] > 0
    assert r["n_gaussians"] > 2000


def _meta_with_grad(grad2d, n_cameras=1, width=10, height=10):
    means2d = torch.zeros(n_cameras, grad2d.shape[0], 2, requires_grad=True)
    means2d.grad = grad2d.expand(n_cameras, -1, -1).clone()
    radii = torch.ones(n_cameras, grad2d.shape[0], 2, dtype=torch.int32)
    return dict(means2d=means2d, radii=radii, width=width, height=height, n_cameras=n_cameras, gaussian_ids=None)


def test_strategy_clones_splits_prunes_and_keeps_adam_state_aligned():
    n = 4
    params = dict(
        means=torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]]),
        quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        scales=torch.log(torch.tensor([[0.001] * 3, [0.05] * 3, [0.001] * 3, [0.001] * 3])),
        opacities=torch.logit(torch.tensor([0.5, 0.5, 0.5, 0.001])),
        colors=torch.arange(n * 3, dtype=torch.float32).reshape(n, 3),
    )
    params = {k: v.clone().requires_grad_(True) for k, v in params.items()}
    optimizers = {k: torch.optim.Adam([v], lr=1e-3) for k, v in params.items()}
    for v in params.values():  # one step so that every parameter has Adam moments
        v.grad = torch.ones_like(v)
    for o in optimizers.values():
        o.step()
    colors, scales = params["colors"].detach().clone(), params["scales"].detach().clone()
    strategy = DensifyStrategy(scene_scale=1.0, grow_grad2d=0.01, grow_scale3d=0.01, prune_opa=0.005,
                               prune_scale3d=0.5, refine_start=1, refine_stop=10, refine_every=1)
    grad = torch.tensor([[0.1, 0.0], [0.1, 0.0], [0.0, 0.0], [0.0, 0.0]])  # high for 0 (small) and 1 (large)
    out = strategy.step_post_backward(params, optimizers, _meta_with_grad(grad), step=1,
                                      generator=torch.Generator().manual_seed(0))
    assert out == dict(cloned=1, split=1, pruned=1)
    # Rows: 0 (kept), 1 (split, first sample), 2 (kept), [3 pruned], clone of 0, second sample of 1.
    assert params["means"].shape == (5, 3)
    torch.testing.assert_close(params["colors"], colors[[0, 1, 2, 0, 1]], rtol=0, atol=0)
    shrunk = scales[1] - torch.log(torch.tensor(1.6))
    torch.testing.assert_close(params["scales"][[1, 4]], shrunk.expand(2, 3))
    assert (params["means"][[1, 4]] - torch.tensor([1.0, 0, 0])).norm(dim=-1).max() < 0.5
    assert not torch.equal(params["means"][1], params["means"][4])
    for k, v in params.items():
        opt = optimizers[k]
        assert opt.param_groups[0]["params"][0] is v and v.requires_grad and v.is_leaf
        state = opt.state[v]
        assert state["exp_avg"].shape == v.shape
        assert (state["exp_avg"][[0, 2]] != 0).all() and (state["exp_avg"][[1, 3, 4]] == 0).all()
    # The optimiser keeps running on the new set.
    for v in params.values():
        v.grad = torch.ones_like(v)
    for o in optimizers.values():
        o.step()


def test_strategy_reads_packed_meta_and_asks_for_retain_grad():
    strategy = DensifyStrategy(refine_start=100)
    params = dict(means=torch.zeros(3, 3))
    meta = _meta_with_grad(torch.zeros(3, 2))
    meta["means2d"].grad = None
    try:
        strategy.step_post_backward(params, {}, meta, step=1)
        raise AssertionError("no error without a means2d gradient")
    except ValueError as e:
        assert "retain_grad" in str(e)
    packed = dict(means2d=torch.zeros(2, 2, requires_grad=True), gaussian_ids=torch.tensor([2, 2]), width=10, height=10,
                  n_cameras=2)
    packed["means2d"].grad = torch.tensor([[0.1, 0.0], [0.0, 0.2]])
    strategy.step_post_backward(params, {}, packed, step=1)
    torch.testing.assert_close(strategy.count, torch.tensor([0.0, 0.0, 2.0]))
    torch.testing.assert_close(strategy.grad2d, torch.tensor([0.0, 0.0, 0.1 * 10 + 0.2 * 10]))
