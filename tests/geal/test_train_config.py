"""geal.config: the run configuration's YAML round trip and its validation errors."""
import pytest

from geal import config


def test_default_config_holds_the_papers_hyper_parameters():
    run = config.load("default")
    for stage in (run.stage1, run.stage2):
        assert stage.lr == pytest.approx(1e-4)
        assert stage.weight_decay == pytest.approx(1e-3)
        assert (stage.lr_step_size, stage.lr_gamma) == (10, 0.5)
        assert (stage.epochs, stage.batch_size) == (50, 8)
        assert stage.text_encoder_lr == pytest.approx(5e-6)
    assert run.stage2.consistency_weight == pytest.approx(0.1)
    assert run.stage1.consistency_weight == 0.0


def test_quickstart_config_loads_and_builds_a_model_config():
    run = config.load("quickstart")
    model_config = run.model_config()
    assert model_config.num_points <= 2048
    assert run.stage1.epochs >= 1 and run.stage2.epochs >= 1


def test_save_then_load_round_trips(tmp_path):
    run = config.from_dict({"stage1": {"epochs": 3, "lr": 2e-4}, "data": {"synth_objects": 5}, "seed": 7,
                            "model": {"feature_dim": 64, "attention_heads": 4, "decoder_heads": 4}})
    path = tmp_path / "run.yaml"
    config.save(run, path)
    again = config.load(path)
    assert again.to_dict() == run.to_dict()
    assert again.model_hash() == run.model_hash()
    assert [p.name for p in tmp_path.iterdir()] == ["run.yaml"]  # no temp file left behind


@pytest.mark.parametrize("raw, message", [
    ({"stage1": {"learning_rate": 1e-3}}, "stage1.*unknown key.*'learning_rate'"),
    ({"stages": {}}, "unknown top-level key.*'stages'"),
    ({"stage2": {"lr": -1.0}}, r"stage2\.lr: expected a learning rate > 0"),
    ({"stage2": {"lr": "fast"}}, r"stage2\.lr: expected a number"),
    ({"stage1": {"epochs": 0}}, r"stage1\.epochs: expected an integer >= 1"),
    ({"stage1": {"batch_size": 2.5}}, r"stage1\.batch_size: expected an integer"),
    ({"stage1": {"lr_gamma": 1.5}}, r"stage1\.lr_gamma"),
    ({"data": {"setting": "novel"}}, r"data\.setting: expected one of seen, unseen"),
    ({"data": {"feature_cache": "yes"}}, r"data\.feature_cache: expected true or false"),
    ({"model": {"no_such_field": 1}}, r"model.*unknown key.*'no_such_field'.*GEALConfig"),
    ({"model": {"lr": 1e-3}}, r"'lr' is a training setting.*stage1\.lr"),
    ({"model": {"feature_dim": 30}}, r"model.*feature_dim"),
    ({"stage2": {"negative_questions": -1}}, r"stage2\.negative_questions: expected an integer >= 0"),
    ({"stage2": {"negative_questions": 1.5}}, r"stage2\.negative_questions: expected an integer"),
    ({"seed": -3}, r"seed: expected an integer >= 0"),
    ([1, 2], "expected a mapping"),
])
def test_bad_values_raise_a_message_naming_the_key(raw, message):
    with pytest.raises(ValueError, match=message):
        config.from_dict(raw)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(FileNotFoundError, match="--config: no such file"):
        config.load(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("stage1: [unclosed\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        config.load(bad)


def test_shipped_names_resolve_even_beside_folders_of_the_same_name(tmp_path, monkeypatch):
    # `geal quickstart --out quickstart` (or any run folder named like a configuration) must not hide
    # the shipped configuration from later commands run in the same directory.
    (tmp_path / "quickstart" / "stage1").mkdir(parents=True)
    (tmp_path / "default").mkdir()
    monkeypatch.chdir(tmp_path)
    assert config.load("quickstart").to_dict() == config.load(config.shipped_config_path("quickstart")).to_dict()
    assert config.load("default").stage1.epochs == 50
    assert config.load("quickstart").stage1.epochs < 50


def test_an_existing_file_wins_over_a_shipped_name_and_a_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quickstart").write_text("seed: 11\n")
    assert config.load("quickstart").seed == 11
    (tmp_path / "runs").mkdir()
    with pytest.raises(FileNotFoundError, match=r"--config: 'runs' is a folder, not a file.*shipped configurations"):
        config.load("runs")
