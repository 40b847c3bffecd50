"""Run configuration of a GEAL training run: one YAML file with the sections ``model``, ``data``,
``stage1``, ``stage2`` (and a top-level ``seed``).

``model`` holds the fields of :class:`geal.models.GEALConfig` (only the ones that differ from its
defaults need to be written). ``data`` says where the data comes from (a dataset folder, or
geal-synth generated on the fly). ``stage1`` / ``stage2`` hold the optimisation hyper-parameters of
SPEC §4 for each stage: Adam lr 1e-4, weight decay 1e-3, StepLR(10, 0.5), 50 epochs, batch 8,
text-encoder lr 5e-6, loss weights (consistency 0.1 in stage 2).

Loading validates everything: an unknown key, a value of the wrong type or out of range raises a
``ValueError`` that names the key (``stage1.lr``) and says what was expected, so a typo in a config
never silently falls back to a default.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any

import yaml

from geal.atomic import atomic_write

# Settings the datasets know (geal.data.open_dataset); kept here so that a config is validated
# before any dataset is opened.
_SETTINGS = ("seen", "unseen")
_SYNTH_FORMATS = ("laso", "piad")
# GEALConfig also carries SPEC §4's training schedule; in a run configuration those values live in
# the stage sections (one per stage), so the model section must not set them (two sources of truth).
_TRAINING_FIELDS_OF_GEALCONFIG = {
    "lr": "lr", "weight_decay": "weight_decay", "step_size": "lr_step_size", "gamma": "lr_gamma",
    "epochs": "epochs", "batch_size": "batch_size", "consistency_weight": "consistency_weight",
    "text_lr": "text_encoder_lr",
}


@dataclass
class DataConfig:
    """Where the training data comes from.

    Attributes:
        root: dataset folder (LASO pickles or PIAD txt files); ``None`` generates geal-synth into
            ``<out>/geal-synth`` (once; reused when it is already there).
        setting: ``seen`` or ``unseen`` split definition.
        synth_objects: number of objects geal-synth generates when ``root`` is ``None``.
        synth_seed: seed of the geal-synth generator.
        synth_format: file format geal-synth writes (``laso`` or ``piad``).
        max_val_samples: cap on the validation samples scored after every epoch (0 = all); model
            selection always uses the validation split, never test.
        feature_cache: cache the frozen 2D backbone's features on disk so later epochs skip it.
    """

    root: str | None = None
    setting: str = "seen"
    synth_objects: int = 48
    synth_seed: int = 0
    synth_format: str = "laso"
    max_val_samples: int = 0
    feature_cache: bool = True


@dataclass
class StageConfig:
    """Optimisation hyper-parameters of one training stage (SPEC §4).

    Attributes:
        epochs: number of epochs.
        batch_size: samples per optimisation step (per process under torchrun).
        lr: Adam learning rate of every trained parameter except the text encoder's.
        weight_decay: Adam weight decay (L2 added to the gradient, as torch.optim.Adam does).
        text_encoder_lr: learning rate of the text encoder (the paper fine-tunes RoBERTa at 5e-6);
            0 freezes it.
        lr_step_size: StepLR period in epochs.
        lr_gamma: StepLR decay factor.
        affordance_weight: weight of the branch's affordance loss (focal BCE + dice_weight x Dice).
        dice_weight: weight of the soft Dice term inside the affordance loss (3 in the paper).
        consistency_weight: weight of the CAM consistency MSE (stage 2; 0.1 in the paper).
        grad_clip: clip the gradient's global norm to this value (0 = no clipping).
        checkpoint_every_steps: also write last.pt every N optimisation steps (0 = once per epoch).
        max_steps_per_epoch: stop an epoch after this many steps (0 = the whole training split).
        group_by_object: fill each batch with every sample of a few objects (all the questions asked
            about one cloud side by side) instead of samples drawn independently. The gradient then
            compares questions on the same shape, which is the signal a question-conditioned model
            needs, and the 3D branch encodes each cloud once per batch.
        negative_questions: per training object, this many extra samples that ask about an
            affordance the object's class does not have, with an all-zero mask
            (geal.data.negatives); 0 adds none.
    """

    epochs: int = 50
    batch_size: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-3
    text_encoder_lr: float = 5e-6
    lr_step_size: int = 10
    lr_gamma: float = 0.5
    affordance_weight: float = 1.0
    dice_weight: float = 3.0
    consistency_weight: float = 0.1
    grad_clip: float = 0.0
    checkpoint_every_steps: int = 0
    max_steps_per_epoch: int = 0
    group_by_object: bool = False
    negative_questions: int = 0


@dataclass
class RunConfig:
    """A whole run: model, data and the two stages.

    Attributes:
        model: fields of geal.models.GEALConfig that differ from its defaults.
        data: where the data comes from.
        stage1: hyper-parameters of stage 1 (2D branch).
        stage2: hyper-parameters of stage 2 (3D branch + CAM up-sampler).
        seed: seed of model initialisation, data order and training noise.
    """

    model: dict = field(default_factory=dict)
    data: DataConfig = field(default_factory=DataConfig)
    stage1: StageConfig = field(default_factory=lambda: StageConfig(consistency_weight=0.0))
    stage2: StageConfig = field(default_factory=StageConfig)
    seed: int = 0

    def stage(self, stage: int) -> StageConfig:
        """The hyper-parameters of ``stage`` (1 or 2)."""
        if stage not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, got {stage!r}")
        return self.stage1 if stage == 1 else self.stage2

    def to_dict(self) -> dict:
        """A plain dict (YAML/JSON/checkpoint friendly) that ``from_dict`` reads back."""
        return {
            "model": copy.deepcopy(self.model),
            "data": dataclasses.asdict(self.data),
            "stage1": dataclasses.asdict(self.stage1),
            "stage2": dataclasses.asdict(self.stage2),
            "seed": self.seed,
        }

    def model_config(self):
        """The geal.models.GEALConfig this run builds (validated)."""
        from geal.models import GEALConfig

        return GEALConfig(**self.model)

    def model_hash(self) -> str:
        """A short hash of the model's full configuration (defaults filled in): two checkpoints
        can load into each other's model exactly when these agree."""
        return config_hash(model_config_dict(self.model))


def model_config_dict(model_section: dict) -> dict:
    """The model section with every GEALConfig default filled in (a plain dict)."""
    from geal.models import GEALConfig

    return _plain(dataclasses.asdict(GEALConfig(**model_section)))


def config_hash(value: Any) -> str:
    """sha1 of a JSON-serialisable value (keys sorted), first 16 hex digits."""
    text = json.dumps(_plain(value), sort_keys=True, default=str)
    return hashlib.sha1(text.encode("utf-8")).hexdigest()[:16]


def _plain(value: Any) -> Any:
    """Tuples to lists, recursively, so YAML/JSON round trips compare equal."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


# --------------------------------------------------------------------------------------------------
# validation


def _type_name(kind) -> str:
    return getattr(kind, "__name__", str(kind))


def _check_value(where: str, value: Any, default: Any, allow_none: bool) -> Any:
    """Check ``value`` against the type of ``default`` and return it (ints widened to floats)."""
    if value is None:
        if allow_none:
            return None
        raise ValueError(f"{where}: expected a value of type {type(default).__name__}, got null")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"{where}: expected a finite number, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        return type(default)(value)
    return value


def _reject_unknown_keys(name: str, raw: dict, known, valid_intro: str) -> None:
    """A typo in a config key must not pass silently: name the unknown keys and list the valid ones."""
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ValueError(
            f"config section {name!r}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"{valid_intro} {', '.join(sorted(known))}"
        )


def _section(cls, raw: Any, name: str, defaults=None):
    """Build dataclass ``cls`` from the mapping ``raw``; unknown keys and bad types raise."""
    base = defaults if defaults is not None else cls()
    if raw is None:
        return base
    if not isinstance(raw, dict):
        raise ValueError(f"config section {name!r}: expected a mapping of keys to values, got {raw!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    _reject_unknown_keys(name, raw, known, "valid keys are")
    values = {}
    for key, value in raw.items():
        default = getattr(base, key)
        # Fields whose default is None (data.root) accept a string or null.
        if default is None:
            if value is not None and not isinstance(value, str):
                raise ValueError(f"{name}.{key}: expected a path string or null, got {value!r}")
            values[key] = value
        else:
            values[key] = _check_value(f"{name}.{key}", value, default, allow_none=False)
    return dataclasses.replace(base, **values)


def _check_stage(stage: StageConfig, name: str) -> None:
    positive_ints = ("epochs", "batch_size", "lr_step_size")
    for key in positive_ints:
        if getattr(stage, key) < 1:
            raise ValueError(f"{name}.{key}: expected an integer >= 1, got {getattr(stage, key)!r}")
    for key in ("checkpoint_every_steps", "max_steps_per_epoch", "negative_questions"):
        if getattr(stage, key) < 0:
            raise ValueError(f"{name}.{key}: expected an integer >= 0, got {getattr(stage, key)!r}")
    if not stage.lr > 0:
        raise ValueError(f"{name}.lr: expected a learning rate > 0, got {stage.lr!r}")
    for key in ("weight_decay", "text_encoder_lr", "affordance_weight", "dice_weight", "consistency_weight",
                "grad_clip"):
        if getattr(stage, key) < 0:
            raise ValueError(f"{name}.{key}: expected a number >= 0, got {getattr(stage, key)!r}")
    if not 0 < stage.lr_gamma <= 1:
        raise ValueError(f"{name}.lr_gamma: expected a factor in (0, 1], got {stage.lr_gamma!r}")
    if stage.affordance_weight == 0 and stage.consistency_weight == 0:
        raise ValueError(f"{name}: affordance_weight and consistency_weight are both 0; nothing to train")


def _check_model_section(raw: Any) -> dict:
    """Validate the model section against geal.models.GEALConfig's fields."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"config section 'model': expected a mapping of GEALConfig fields, got {raw!r}")
    try:
        from geal.models import GEALConfig
    except ImportError as error:  # the model package is part of geal; say what is missing
        raise ValueError(f"cannot validate the model section: geal.models failed to import ({error})") from error
    known = {f.name: f for f in dataclasses.fields(GEALConfig)}
    _reject_unknown_keys("model", raw, known, "valid keys are the fields of geal.models.GEALConfig:")
    moved = sorted(set(raw) & set(_TRAINING_FIELDS_OF_GEALCONFIG))
    if moved:
        raise ValueError(
            "config section 'model': " + "; ".join(
                f"{key!r} is a training setting, set it per stage as stage1.{_TRAINING_FIELDS_OF_GEALCONFIG[key]} / "
                f"stage2.{_TRAINING_FIELDS_OF_GEALCONFIG[key]}" for key in moved)
        )
    defaults = GEALConfig()
    checked = {}
    for key, value in raw.items():
        default = getattr(defaults, key)
        checked[key] = value if default is None else _check_value(f"model.{key}", value, default, allow_none=True)
    try:
        GEALConfig(**checked)  # GEALConfig's own checks (ranges, choices) run here
    except (TypeError, ValueError) as error:
        raise ValueError(f"config section 'model': {error}") from error
    return _plain(checked)


def from_dict(raw: Any, source: str = "config") -> RunConfig:
    """Validate a plain mapping and build a :class:`RunConfig`.

    Args:
        raw: mapping with the sections model, data, stage1, stage2 and the key seed.
        source: where it came from, for error messages.

    Returns:
        The validated RunConfig.

    Raises:
        ValueError: unknown key, wrong type or bad value (the message names the key).
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: expected a mapping with sections model, data, stage1, stage2; got {raw!r}")
    sections = ("model", "data", "stage1", "stage2", "seed")
    unknown = sorted(set(raw) - set(sections))
    if unknown:
        raise ValueError(
            f"{source}: unknown top-level key(s) {', '.join(map(repr, unknown))}; valid keys are {', '.join(sections)}"
        )
    defaults = RunConfig()
    data = _section(DataConfig, raw.get("data"), "data")
    if data.setting not in _SETTINGS:
        raise ValueError(f"data.setting: expected one of {', '.join(_SETTINGS)}, got {data.setting!r}")
    if data.synth_format not in _SYNTH_FORMATS:
        raise ValueError(f"data.synth_format: expected one of {', '.join(_SYNTH_FORMATS)}, got {data.synth_format!r}")
    if data.synth_objects < 1:
        raise ValueError(f"data.synth_objects: expected an integer >= 1, got {data.synth_objects!r}")
    if data.max_val_samples < 0:
        raise ValueError(f"data.max_val_samples: expected an integer >= 0, got {data.max_val_samples!r}")
    stage1 = _section(StageConfig, raw.get("stage1"), "stage1", defaults.stage1)
    stage2 = _section(StageConfig, raw.get("stage2"), "stage2", defaults.stage2)
    _check_stage(stage1, "stage1")
    _check_stage(stage2, "stage2")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return RunConfig(model=_check_model_section(raw.get("model")), data=data, stage1=stage1, stage2=stage2, seed=seed)


def load(path: str | os.PathLike) -> RunConfig:
    """Read and validate a YAML run configuration.

    Name resolution: an argument that is an existing *file* is read as that file; otherwise a name
    of a shipped configuration (``default``, ``quickstart``) reads the shipped one, even when the
    working directory holds a folder of that name (``geal quickstart --out quickstart`` makes one).

    Args:
        path: a .yaml/.yml file, or the name of a shipped configuration (``default``, ``quickstart``).

    Returns:
        The validated RunConfig.

    Raises:
        FileNotFoundError: no such file or shipped configuration (a folder is not a configuration).
        ValueError: the file is not valid YAML, or a key or value is wrong.
    """
    path = os.fspath(path)
    shipped = shipped_configs()
    if not os.path.isfile(path) and path in shipped:
        path = shipped_config_path(path)
    if not os.path.isfile(path):
        problem = f"{path!r} is a folder, not a file" if os.path.isdir(path) else f"no such file {path!r}"
        raise FileNotFoundError(f"--config: {problem} (shipped configurations: {', '.join(shipped)})")
    try:
        with open(path, "r", encoding="utf-8") as handle:
            raw = yaml.safe_load(handle)
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not valid YAML ({error})") from error
    except UnicodeDecodeError as error:
        raise ValueError(f"{path}: not a text file ({error})") from error
    return from_dict(raw, source=path)


def save(config: RunConfig, path: str | os.PathLike) -> None:
    """Write ``config`` as YAML, atomically (temp file in the same folder, then os.replace)."""
    with atomic_write(path, "w", encoding="utf-8") as out:
        yaml.safe_dump(config.to_dict(), out, sort_keys=False)


def shipped_config_path(name: str) -> str:
    """Path of a configuration shipped in geal/configs (``default`` or ``quickstart``)."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", f"{name}.yaml")


def shipped_configs() -> list[str]:
    """Names of the configurations shipped in geal/configs."""
    folder = os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs")
    if not os.path.isdir(folder):
        return []
    return sorted(name[:-5] for name in os.listdir(folder) if name.endswith(".yaml"))
