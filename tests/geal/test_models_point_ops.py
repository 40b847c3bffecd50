"""Point ops against brute-force references."""
import pytest
import torch
import torch.nn.functional as F

from geal.models.point_ops import (ball_query, farthest_point_sample, gather_points, interpolation_column_weights,
                                   multi_level_interpolate, three_nn_interpolate, three_nn_weights, weighted_bag_sum)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cloud(B=2, N=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g) * 2 - 1


def test_fps_picks_are_farthest_brute_force():
    pts = _cloud()
    idx = farthest_point_sample(pts, 32)
    assert idx.shape == (2, 32) and idx.dtype == torch.long
    for b in range(2):
        chosen = [0]
        for _ in range(31):
            d = torch.cdist(pts[b], pts[b, chosen]).min(dim=1).values
            chosen.append(int(d.argmax()))
        assert idx[b].tolist() == chosen
        assert len(set(idx[b].tolist())) == 32  # never picks a point twice


def test_fps_rejects_bad_sample_count():
    with pytest.raises(ValueError, match="num_samples"):
        farthest_point_sample(_cloud(N=10), 11)
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        farthest_point_sample(torch.zeros(10, 3), 2)


def test_ball_query_matches_brute_force_with_pad_by_first():
    pts = _cloud(N=300)
    centres = gather_points(pts, farthest_point_sample(pts, 20))
    radius, K = 0.35, 16
    idx = ball_query(pts, centres, radius, K)
    assert idx.shape == (2, 20, K)
    for b in range(2):
        for s in range(20):
            inside = torch.nonzero(((pts[b] - centres[b, s]) ** 2).sum(-1) <= radius ** 2).flatten().tolist()
            expect = inside[:K] + [inside[0]] * max(0, K - len(inside))
            assert idx[b, s].tolist() == expect
    # every returned index lies inside the ball
    d = ((gather_points(pts, idx) - centres.unsqueeze(2)) ** 2).sum(-1)
    assert (d <= radius ** 2 + 1e-6).all()


def test_ball_query_empty_ball_returns_zeros():
    pts = torch.zeros(1, 5, 3)
    centre = torch.full((1, 1, 3), 5.0)
    assert ball_query(pts, centre, 0.1, 4).tolist() == [[[0, 0, 0, 0]]]


def test_three_nn_weights_sum_to_one_and_pick_nearest():
    src = _cloud(N=50, seed=1)
    tgt = _cloud(N=80, seed=2)
    idx, w = three_nn_weights(tgt, src)
    assert idx.shape == (2, 80, 3) and w.shape == (2, 80, 3)
    assert torch.allclose(w.sum(-1), torch.ones(2, 80), atol=1e-6)
    brute = torch.cdist(tgt, src).topk(3, dim=2, largest=False).indices
    assert torch.equal(idx.sort(-1).values, brute.sort(-1).values)
    # inverse-distance: the nearest gets the largest weight
    d = torch.cdist(tgt, src).gather(2, idx)
    assert ((w.argmax(-1) == d.argmin(-1))).all()


def test_three_nn_interpolate_reproduces_known_points_and_is_differentiable():
    src = _cloud(N=40, seed=3)
    feat = torch.randn(2, 40, 5, requires_grad=True)
    out = three_nn_interpolate(src, src, feat)  # targets coincide with sources
    assert torch.allclose(out, feat, atol=1e-4)
    out.sum().backward()
    assert feat.grad is not None and torch.isfinite(feat.grad).all()
    # linear functions are reproduced exactly by convex weights only if constant: check constants
    const = torch.ones(2, 40, 1) * 3.0
    assert torch.allclose(three_nn_interpolate(_cloud(N=7), src, const), torch.full((2, 7, 1), 3.0))


def test_three_nn_with_fewer_than_three_sources():
    src = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    out = three_nn_interpolate(torch.tensor([[[0.25, 0, 0]]]), src, torch.tensor([[[0.0], [1.0]]]))
    assert torch.allclose(out, torch.tensor([[[0.25]]]), atol=1e-5)


def test_ball_query_more_slots_than_points():
    pts = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [3.0, 0, 0]]])
    idx = ball_query(pts, pts[:, :1], 0.5, 5)
    assert idx.tolist() == [[[0, 1, 0, 0, 0]]]


def test_gather_points_gradient_accumulates_repeated_rows():
    values = torch.randn(2, 4, 3, requires_grad=True)
    index = torch.tensor([[0, 0, 3], [1, 2, 2]])
    out = gather_points(values, index)
    assert torch.equal(out[0, 1], values[0, 0]) and torch.equal(out[1, 0], values[1, 1])
    out.sum().backward()
    assert values.grad[0, 0].tolist() == [2.0, 2.0, 2.0] and values.grad[0, 1].tolist() == [0.0, 0.0, 0.0]


def test_multi_level_interpolate_is_the_weighted_sum_of_the_levels_values_and_gradients():
    g = torch.Generator().manual_seed(3)
    targets = _cloud(B=3, N=90, seed=4).double()
    sources = [_cloud(B=3, N=n, seed=5 + n).double() for n in (20, 7, 2)]  # k = 3, 3 and 2 neighbours
    feats = [torch.randn(3, s.shape[1], 6, generator=g, dtype=torch.double, requires_grad=True) for s in sources]
    level_weights = torch.rand(3, 3, generator=g, dtype=torch.double).softmax(-1).requires_grad_(True)
    neighbours = [three_nn_weights(targets, s) for s in sources]
    fused = multi_level_interpolate(neighbours, feats, level_weights)
    reference = sum(level_weights[:, i, None, None] * three_nn_interpolate(targets, s, f)
                    for i, (s, f) in enumerate(zip(sources, feats)))
    assert fused.shape == (3, 90, 6)
    assert torch.allclose(fused, reference, atol=1e-12)
    cotangent = torch.randn(fused.shape, generator=g, dtype=torch.double)
    got = torch.autograd.grad(fused, feats + [level_weights], cotangent)
    want = torch.autograd.grad(reference, feats + [level_weights], cotangent, retain_graph=True)
    for a, b in zip(got, want):
        assert torch.allclose(a, b, atol=1e-12)
    with pytest.raises(ValueError, match="agree"):
        multi_level_interpolate(neighbours[:2], feats, level_weights)
    # a per-cloud base term, looked up in the same pass: clouds 0 and 1 of two, for samples 0, 1, 0
    base = torch.randn(2, 90, 6, generator=g, dtype=torch.double, requires_grad=True)
    which = torch.tensor([0, 1, 0])
    with_base = multi_level_interpolate(neighbours, feats, level_weights, base=base, base_index=which)
    assert torch.allclose(with_base, reference + base[which], atol=1e-12)
    got = torch.autograd.grad(with_base, [base, level_weights], cotangent)
    want = torch.autograd.grad(reference + base[which], [base, level_weights], cotangent)
    for a, b in zip(got, want):
        assert torch.allclose(a, b, atol=1e-12)
    with pytest.raises(ValueError, match="base"):
        multi_level_interpolate(neighbours, feats, level_weights, base=base[:, :10], base_index=which)


def test_interpolation_column_weights_give_the_mean_of_the_interpolation():
    g = torch.Generator().manual_seed(6)
    targets, sources = _cloud(B=2, N=120, seed=7), _cloud(B=2, N=15, seed=8)
    feats = torch.randn(2, 15, 5, generator=g)
    idx, weight = three_nn_weights(targets, sources)
    columns = interpolation_column_weights(idx, weight, 15)
    assert columns.shape == (2, 15)
    assert torch.allclose(columns.sum(1), torch.ones(2), atol=1e-6)
    mean = three_nn_interpolate(targets, sources, feats).mean(1)
    assert torch.allclose(torch.bmm(columns[:, None], feats)[:, 0], mean, atol=1e-5)


def _bag_case(dtype, R=40, K=4, T=13, C=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    index = torch.randint(0, T - 2, (R, K), generator=g)  # rows T-2, T-1 are never looked up
    index[0] = 3  # one output row looking up the same table row K times
    weight = torch.rand(R, K, generator=g, dtype=dtype)
    table = torch.randn(T, C, generator=g, dtype=dtype)
    return index, weight, table


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_weighted_bag_sum_matches_embedding_bag_values_and_table_gradient(dtype):
    index, weight, table = _bag_case(dtype)
    cot = torch.randn(index.shape[0], table.shape[1], dtype=dtype, generator=torch.Generator().manual_seed(1))
    ours_table = table.clone().requires_grad_()
    ref_table = table.clone().requires_grad_()
    ours = weighted_bag_sum(index, weight, ours_table)
    ref = F.embedding_bag(index, ref_table, mode="sum", per_sample_weights=weight)
    torch.testing.assert_close(ours, ref, rtol=0, atol=0)
    ours.backward(cot)
    ref.backward(cot)
    torch.testing.assert_close(ours_table.grad, ref_table.grad)
    assert torch.all(ours_table.grad[-2:] == 0)  # rows no lookup reads get no gradient
    # the table gradient by definition: sum over lookups of weight * the output row's cotangent
    expected = torch.zeros_like(table)
    for r in range(index.shape[0]):
        for k in range(index.shape[1]):
            expected[index[r, k]] += weight[r, k] * cot[r]
    torch.testing.assert_close(ours_table.grad, expected)


def test_weighted_bag_sum_gradcheck_float64():
    index, weight, table = _bag_case(torch.float64, R=9, K=3, T=7, C=3)
    table.requires_grad_()
    assert torch.autograd.gradcheck(lambda t: weighted_bag_sum(index, weight, t), (table,))


def test_weighted_bag_sum_with_weight_gradient_takes_embedding_bags_path():
    index, weight, table = _bag_case(torch.float64)
    weight.requires_grad_()
    table.requires_grad_()
    weighted_bag_sum(index, weight, table).sum().backward()
    assert weight.grad is not None and torch.all(torch.isfinite(weight.grad))
    # d/dw[r, k] of sum(out) = sum of table row index[r, k]
    torch.testing.assert_close(weight.grad, table.detach().sum(1)[index])


def test_weighted_bag_sum_gradient_is_the_same_bits_on_one_and_two_threads():
    index, weight, table = _bag_case(torch.float32, R=4096, K=9, T=300, C=64)
    cot = torch.randn(4096, 64, generator=torch.Generator().manual_seed(2))
    grads = []
    previous = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            t = table.clone().requires_grad_()
            weighted_bag_sum(index, weight, t).backward(cot)
            grads.append(t.grad)
    finally:
        torch.set_num_threads(previous)
    assert torch.equal(grads[0], grads[1])
