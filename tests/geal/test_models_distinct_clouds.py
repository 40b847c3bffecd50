"""DistinctClouds: a grouped batch's distinct clouds, and the gather back to samples.

The gather's backward sums the gradients of the samples that share a cloud. That sum must come out
the same bits on every run and thread count, or two identical training runs drift apart.
"""
import pytest
import torch

from geal.models.distinct_clouds import DistinctClouds


def _grouped_points(generator):
    clouds = torch.rand(3, 64, 3, generator=generator)
    # two questions of cloud 1, four of cloud 0 (across the middle of the batch, where 2 threads split it), two of 2
    order = torch.tensor([1, 1, 0, 0, 0, 0, 2, 2])
    return clouds[order]


def test_distinct_clouds_are_numbered_by_first_appearance():
    points = _grouped_points(torch.Generator().manual_seed(0))
    clouds = DistinctClouds.of(points)
    assert clouds.points.shape == (3, 64, 3)
    assert clouds.inverse.tolist() == [0, 0, 1, 1, 1, 1, 2, 2]
    assert clouds.first.tolist() == [0, 2, 6]
    assert torch.equal(clouds.per_sample(clouds.points), points)
    assert torch.equal(clouds.per_sample(torch.arange(3)), clouds.inverse)  # integer values too


def test_an_ungrouped_batch_is_passed_through():
    points = torch.rand(4, 16, 3, generator=torch.Generator().manual_seed(1))
    clouds = DistinctClouds.of(points)
    assert clouds.all_distinct and clouds.points is points
    values = torch.rand(4, 5)
    assert clouds.per_sample(values) is values


@pytest.mark.parametrize("threads", [1, 2])
def test_the_gradient_of_a_shared_cloud_is_the_sum_of_its_samples_in_batch_order(threads):
    """Bit for bit, on 1 and on 2 threads: each cloud's gradient is ((g_a + g_b) + g_c) over its
    samples in batch order. The former ``values[inverse]`` failed this on 2 threads: its backward
    (an accumulating index_put) adds with atomics from both threads, in whatever order they run."""
    generator = torch.Generator().manual_seed(2)
    clouds = DistinctClouds.of(_grouped_points(generator))
    values = torch.randn(3, 128, 128, generator=generator, requires_grad=True)  # 49k gathered floats: ATen's parallel size
    cotangent = torch.randn(8, 128, 128, generator=generator)
    expected = torch.zeros(3, 128, 128)
    for sample, cloud in enumerate(clouds.inverse.tolist()):
        expected[cloud] += cotangent[sample]
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for _ in range(20):  # an order that follows the scheduler shows up within a few tries
            values.grad = None
            clouds.per_sample(values).backward(cotangent)
            assert torch.equal(values.grad, expected)
    finally:
        torch.set_num_threads(before)
