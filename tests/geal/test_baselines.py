"""geal.baselines, geal.question_sensitivity and the confidence intervals of geal.metrics, on tiny
geal-synth folders: what each baseline knows shows in its figures, and the question figures tell a
question-blind predictor from one that reads the affordance."""
import numpy as np
import pytest
import torch

from geal.baselines import (PROFILE_BINS, HeightBaseline, HeightProfilePrior, RandomBaseline, fitted_baselines,
                            normalized_height)
from geal.data import open_dataset
from geal.evaluate import evaluate_predictor
from geal.metrics import bootstrap_ci, seed_ci
from geal.question_sensitivity import mask_predictor, question_sensitivity
from training_fixtures import write_tiny_laso


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    # train: two mugs, a bottle and a chair; test: a mug and a bottle (several affordances each)
    return write_tiny_laso(tmp_path_factory.mktemp("laso"), train_objects=(0, 19, 1, 3), val_objects=(38,),
                           test_objects=(57, 20))


def test_normalized_height_spans_zero_to_one_per_cloud():
    points = torch.tensor([[[0.0, -2.0, 0.0], [0.0, 0.0, 0.0], [0.0, 2.0, 0.0]],
                           [[0.0, 5.0, 1.0], [1.0, 5.0, 0.0], [0.0, 5.0, 0.0]]])
    height = normalized_height(points)
    assert torch.allclose(height[0], torch.tensor([0.0, 0.5, 1.0]))
    assert torch.equal(height[1], torch.full((3,), 0.5))  # a flat cloud has no height to rank by


def test_height_profile_prior_is_the_mean_training_label_per_height_bin(folder):
    train = open_dataset(folder, "train", training=False)
    prior = HeightProfilePrior("affordance").fit(train)
    # recompute the "grasp" profile by hand
    sums, counts = np.zeros(PROFILE_BINS), np.zeros(PROFILE_BINS)
    for i in range(len(train)):
        sample = train[i]
        if sample["affordance"] != "grasp":
            continue
        bins = np.minimum((normalized_height(sample["points"][None])[0].numpy() * PROFILE_BINS).astype(int),
                          PROFILE_BINS - 1)
        np.add.at(sums, bins, sample["mask"].numpy())
        np.add.at(counts, bins, 1)
    expected = np.where(counts > 0, sums / np.maximum(counts, 1), 0)
    assert np.allclose(prior.profiles["grasp"].numpy(), expected, atol=1e-6)
    # an affordance that training never saw falls back to the profile over every affordance
    points = train[0]["points"][None]
    assert torch.equal(prior(points, ["q"], ["mug"], ["no-such-affordance"]),
                       prior.fallback[(normalized_height(points) * PROFILE_BINS).long().clamp(0, PROFILE_BINS - 1)])
    with pytest.raises(RuntimeError, match="fit"):
        HeightProfilePrior()(points, ["q"], ["mug"], ["grasp"])
    with pytest.raises(ValueError, match="key"):
        HeightProfilePrior("shape")


def test_baselines_score_the_paper_metrics_and_random_is_chance(folder):
    train = open_dataset(folder, "train", training=False)
    test = open_dataset(folder, "test", training=False)
    results = {name: evaluate_predictor(p, test, progress=False, return_samples=True)
               for name, p in fitted_baselines(train).items()}
    for result in results.values():
        assert result["num_samples"] == len(test)
        assert 0.0 <= result["overall"]["aiou"] <= 1.0
    assert abs(results["random"]["overall"]["auc"] - 0.5) < 0.05
    # the same sample always gets the same random draw
    points = test[0]["points"][None]
    assert torch.equal(RandomBaseline()(points, ["q"], ["mug"], ["grasp"]),
                       RandomBaseline()(points, ["other question"], ["mug"], ["grasp"]))
    # the class prior reads no question: every affordance of a test mug gets the same map
    prior = fitted_baselines(train)["class_height_prior"]
    maps = prior(points.expand(2, -1, -1), ["a", "b"], ["mug", "mug"], ["grasp", "contain"])
    assert torch.equal(maps[0], maps[1])


def test_question_sensitivity_separates_blind_from_question_aware_predictors(folder):
    train = open_dataset(folder, "train", training=False)
    test = open_dataset(folder, "test", training=False)
    blind = question_sensitivity(HeightBaseline(), test)
    assert blind["objects"] == 2 and blind["question_pairs"] > 0
    assert blind["median_correlation"] == pytest.approx(1.0)
    assert blind["own_minus_other"] == pytest.approx(0.0)
    aware = question_sensitivity(HeightProfilePrior("affordance").fit(train), test)
    assert aware["median_correlation"] < 1.0
    assert aware["own_minus_other"] > 0.0

    perfect = question_sensitivity(mask_predictor(test), test)  # reads the answer off the test masks
    assert perfect["own_auc"] == pytest.approx(1.0)
    assert perfect["own_minus_other"] > 0.2
    # its correlation is the masks' own: every pair of an object's masks, by hand
    samples = [test[i] for i in range(len(test))]
    by_shape = {}
    for s in samples:
        by_shape.setdefault(s["shape_id"], []).append(s["mask"].double().numpy())
    pairs = [np.corrcoef(m[a], m[b])[0, 1] for m in by_shape.values() if len(m) >= 2
             for a in range(len(m)) for b in range(a + 1, len(m))]
    assert perfect["median_correlation"] == pytest.approx(float(np.median(pairs)))


def test_mask_predictor_refuses_a_cloud_or_affordance_it_has_no_mask_for(folder):
    test = open_dataset(folder, "test", training=False)
    predict = mask_predictor(test)
    sample = test[0]
    points = sample["points"][None]
    assert torch.equal(predict(points, ["q"], [sample["object_class"]], [sample["affordance"]])[0],
                       sample["mask"].float())
    with pytest.raises(ValueError, match="no mask of 'fly'"):
        predict(points, ["q"], [sample["object_class"]], ["fly"])
    with pytest.raises(ValueError, match="no mask"):
        predict(points + 1.0, ["q"], [sample["object_class"]], [sample["affordance"]])


def test_question_sensitivity_needs_objects_with_several_affordances(tmp_path):
    # a mug's four affordances in test, but keep only one sample: no qualifying object
    folder = write_tiny_laso(tmp_path, train_objects=(0,), val_objects=(19,), test_objects=(57,))
    test = open_dataset(folder, "test", training=False)
    test.entries = test.entries[:1]
    with pytest.raises(ValueError, match="two or more affordances"):
        question_sensitivity(HeightBaseline(), test)


def test_bootstrap_and_seed_intervals():
    values = [0.6, 0.7, None, 0.8, 0.65, 0.75]
    ci = bootstrap_ci(values, resamples=500, seed=1)
    assert ci["count"] == 5 and ci["low"] <= ci["mean"] <= ci["high"]
    assert ci["mean"] == pytest.approx(0.7)
    assert ci == bootstrap_ci(values, resamples=500, seed=1)  # reproducible
    assert bootstrap_ci([None])["mean"] is None
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci(values, level=1.5)
    seeds = seed_ci([0.70, 0.72, 0.74])
    # t(0.975, 2) = 4.303; std 0.02 / sqrt(3)
    assert seeds["high"] - seeds["mean"] == pytest.approx(4.3027 * 0.02 / np.sqrt(3), rel=1e-3)
    assert seed_ci([0.7])["low"] == seed_ci([0.7])["high"] == 0.7
