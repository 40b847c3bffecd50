"""A tiny, untrained GEAL checkpoint for the evaluation and prediction tests (real modules and the
real pretrained text / image weights from the wheels; only the sizes are small)."""
import torch

from geal.checkpoint import save_checkpoint
from geal.config import RunConfig

# Few centroids and narrow layers keep a forward pass on 2,048 points well under a second.
TINY_MODEL = dict(
    num_points=256, feature_dim=64, sa1_npoint=32, sa2_npoint=16, sa3_npoint=8,
    sa1_nsample=(8, 8, 8), sa2_nsample=(8, 8), sa3_nsample=(4, 4),
    sa1_mlps=((8, 16), (8, 16), (8, 16)), sa2_mlps=((32, 32), (32, 32)), sa3_mlps=((32, 32), (32, 32)),
    fp3_mlp=(64,), fp2_mlp=(64,), fp1_mlp=(64,),
    ffn_dim=64, decoder_ffn_dim=64, mixer_channel_hidden=64, mixer_token_hidden=16,
    cam_dims=(32, 16), cam_up_channels=(16, 16, 16),
    text_finetune=False, dropout=0.0,
)


def tiny_run_config(**model_overrides) -> RunConfig:
    """RunConfig whose model section is TINY_MODEL (+ overrides, e.g. use_2d=False)."""
    section = dict(TINY_MODEL)
    section.update(model_overrides)
    return RunConfig(model={k: list(v) if isinstance(v, tuple) else v for k, v in section.items()})


def write_tiny_checkpoint(path, stage: int = 2, seed: int = 0, **model_overrides):
    """Builds the tiny model (seeded) and writes it as a `geal train` checkpoint.

    Returns:
        the path.
    """
    from geal.models import GEAL

    torch.manual_seed(seed)
    run_config = tiny_run_config(**model_overrides)
    model = GEAL(run_config.model_config())
    model.eval()
    save_checkpoint(path, model=model, run_config=run_config.to_dict(), stage=stage, epoch=1,
                    model_hash=run_config.model_hash())
    return path
