"""The GEAL model: a 3D branch (PointNet++ MSG) and a 2D branch (a frozen image backbone on
Gaussian-splatted depth renders), each with text-conditioned alignment, granularity-adaptive
fusion and a dynamic-kernel decoder, tied together by the consistency alignment module (CAM).

Inference uses the 3D branch only. Training (geal.train) runs stage 1 (2D branch) then stage 2
(3D branch + CAM); `set_stage` decides what is trainable and keeps frozen parts in eval mode.
"""
from __future__ import annotations

import hashlib
import inspect
import json
from typing import Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geal.models.backbone2d import Backbone2D
from geal.models.cam import CAM
from geal.models.conditioning import FiLM, SentenceEmbedding
from geal.models.config import GEALConfig
from geal.models.decoder import DynamicKernelDecoder
from geal.models.distinct_clouds import DistinctClouds
from geal.models.fusion import GAFM, TextVisualAlignment
from geal.models.geometry_cache import GeometryCache
from geal.models.linear import Linear
from geal.models.point_ops import interpolation_column_weights, multi_level_interpolate
from geal.models.pointnet2 import PointNet2MSG
from geal.models.text import TextEncoder, TextProjection

BRANCHES = ("3d", "2d", "cam")
PROMPT_2D = "This is a depth map of a {object} viewed from the {view}. {question}"


class GEAL(nn.Module):
    """GEAL (CVPR 2025) for language-guided 3D affordance segmentation.

    Args:
        config: GEALConfig; use_2d=False builds the 3D branch only, use_cam=False drops CAM,
            use_gafm=False replaces the multi-level fusion by the last (coarsest) level.

    Submodule names matter to geal.train: `text_encoder` (the pretrained transformer, trained at
    its own learning rate) versus everything else.
    """

    def __init__(self, config: Optional[GEALConfig] = None):
        super().__init__()
        config = config or GEALConfig()
        if not isinstance(config, GEALConfig):
            raise ValueError(f"config must be a GEALConfig, got {type(config).__name__}")
        self.config = c = config
        D = c.feature_dim
        self.text_encoder = TextEncoder(c.text_encoder, D, c.text_max_tokens, finetune=c.text_finetune)
        H = self.text_encoder.hidden_dim

        def alignment() -> TextVisualAlignment:
            return TextVisualAlignment(D, c.attention_heads, c.ffn_dim, c.text_max_tokens,
                                       c.mixer_token_hidden, c.mixer_channel_hidden, c.dropout)

        def decoder() -> DynamicKernelDecoder:
            return DynamicKernelDecoder(D, c.decoder_heads, c.decoder_ffn_dim, c.decoder_layers, c.dropout,
                                        sentence_kernel=c.sentence_conditioning)

        def sentence() -> tuple:
            """(sentence embedding, FiLM) of one branch, or (None, None) for token-only conditioning."""
            if not c.sentence_conditioning:
                return None, None
            return SentenceEmbedding(H, D), FiLM(D)

        # 3D branch.
        self.pointnet = PointNet2MSG(c)
        self.text_proj3d = TextProjection(H, D)
        self.level_proj3d = nn.ModuleList(nn.Sequential(Linear(ch, D), nn.LayerNorm(D))
                                          for ch in self.pointnet.level_dims)
        self.align3d = nn.ModuleList(alignment() for _ in self.pointnet.level_dims)
        self.gafm3d = GAFM(D, c.gafm_levels, c.gafm_min_noise) if c.use_gafm else None
        self.point_proj3d = Linear(self.pointnet.out_dim, D)
        self.norm3d = nn.LayerNorm(D)
        self.sentence3d, self.film3d = sentence()
        self.decoder3d = decoder()
        # 2D branch.
        self.backbone = None
        if c.use_2d:
            self.backbone = Backbone2D(c.backbone)
            self.text_proj2d = TextProjection(H, D)
            self.level_proj2d = nn.ModuleList(nn.Conv2d(ch, D, 1) for ch in self.backbone.level_channels)
            self.level_norm2d = nn.LayerNorm(D)
            self.gafm2d = GAFM(D, c.gafm_levels, c.gafm_min_noise) if c.use_gafm else None
            self.align2d = alignment()
            self.sentence2d, self.film2d = sentence()
            self.decoder2d = decoder()
        self.cam = CAM(self.pointnet.out_dim, D, c.cam_dims, c.cam_up_channels, c.image_size) if c.use_cam else None
        self._frozen: list[nn.Module] = []
        self.stage: Optional[int] = None
        # PointNet++'s sampling and grouping per cloud, reused when a cloud comes back (every epoch)
        self.geometry_cache = GeometryCache()

    # ------------------------------------------------------------------ stages and modes

    def _branch_modules(self, which: str) -> list[nn.Module]:
        if which == "3d":
            mods = [self.pointnet, self.text_proj3d, self.level_proj3d, self.align3d, self.point_proj3d,
                    self.norm3d, self.sentence3d, self.film3d, self.decoder3d, self.gafm3d]
        else:
            if not self.config.use_2d:
                return []
            mods = [self.text_proj2d, self.level_proj2d, self.level_norm2d, self.gafm2d, self.align2d,
                    self.sentence2d, self.film2d, self.decoder2d]
        return [m for m in mods if m is not None]

    def set_stage(self, stage: int) -> list[nn.Parameter]:
        """Freeze / unfreeze for a training stage (SPEC §4) and return the trainable parameters.

        Stage 1: the 2D branch trains (text projection, level projections, GAFM, alignment,
        decoder); the 2D backbone stays frozen. Stage 2: the 3D branch trains, and CAM's 3D
        projection and 2D up-sampler; the rest of the 2D branch is frozen. The transformer text
        encoder trains in both stages when config.text_finetune (geal.train gives it its own lr).
        Frozen modules are put in eval mode and stay there across `train()` calls.

        Args:
            stage: 1 or 2.

        Returns:
            list of the parameters with requires_grad=True.
        """
        if stage not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, got {stage!r}")
        if stage == 1 and not self.config.use_2d:
            raise ValueError("stage 1 trains the 2D branch, but this model has use_2d=False")
        self.requires_grad_(False)
        trained = self._branch_modules("2d" if stage == 1 else "3d")
        if stage == 2 and self.cam is not None:
            trained.append(self.cam)
        if self.config.text_finetune:
            trained.append(self.text_encoder.transformer)
        for m in trained:
            m.requires_grad_(True)
        frozen = self._branch_modules("3d" if stage == 1 else "2d")
        if not self.config.text_finetune:
            frozen.append(self.text_encoder.transformer)
        if stage == 1 and self.cam is not None:
            frozen.append(self.cam)
        if self.backbone is not None:
            frozen.append(self.backbone)
        self._frozen = frozen
        self.stage = stage
        self.train(self.training)
        return [p for p in self.parameters() if p.requires_grad]

    def train(self, mode: bool = True) -> "GEAL":
        super().train(mode)
        for m in self._frozen:
            m.eval()  # frozen BatchNorm statistics, no dropout, no GAFM noise
        return self

    # ------------------------------------------------------------------ 2D backbone features

    def backbone_features(self, points: Tensor) -> tuple[Tensor, ...]:
        """The frozen 2D backbone's multi-level features of the 12 depth renders.

        Args:
            points: Tensor  # [B, N, 3]

        Returns:
            tuple of 3 tensors [B*12, C_l, h_l, w_l] (fine to coarse), views object-major.
        """
        if self.backbone is None:
            raise ValueError("backbone_features needs the 2D branch (config.use_2d=True)")
        from geal.render import render_depth_images

        self._check_points(points)
        with torch.no_grad():
            images = render_depth_images(points)  # [B, 12, 3, H, W]
            images = images.reshape(-1, *images.shape[2:]).to(next(self.backbone.parameters()).device)
            return tuple(self.backbone(images))

    def cache_key(self) -> str:
        """sha256 over everything that determines `backbone_features`: the backbone and its weights'
        digest, the image size, the camera rig and the source of geal.render (any change to the
        rendering code invalidates cached features)."""
        if self.backbone is None:
            raise ValueError("cache_key needs the 2D branch (config.use_2d=True)")
        import geal.render as render

        rig = render.camera_rig(dtype=torch.float64)
        payload = {
            "backbone": self.backbone.identity,
            "image_size": self.config.image_size,
            "levels": list(self.backbone.level_channels),
            "viewmats": rig.viewmats.flatten().tolist(),
            "Ks": rig.Ks.flatten().tolist(),
            "views": list(rig.view_names),
            "render_source": hashlib.sha256(inspect.getsource(render).encode()).hexdigest(),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:32]

    # ------------------------------------------------------------------ forward

    @staticmethod
    def _check_points(points: Tensor) -> None:
        if not isinstance(points, Tensor) or points.dim() != 3 or points.shape[-1] != 3:
            shape = tuple(points.shape) if isinstance(points, Tensor) else type(points).__name__
            raise ValueError(f"points must be a float Tensor [B, N, 3], got {shape}")
        if not points.is_floating_point():
            raise ValueError(f"points must be floating point, got {points.dtype}")
        if not torch.isfinite(points).all():
            raise ValueError("points contain NaN or Inf")

    def forward(self, points: Tensor, questions: Sequence[str], object_classes: Sequence[str],
                branches: Sequence[str] = ("3d",), backbone_features: Optional[Sequence[Tensor]] = None) -> dict:
        """
        Args:
            points: Tensor  # [B, N, 3]
            questions: B questions.
            object_classes: B object class names (used by the 2D prompts).
            branches: any of "3d", "2d" and "cam". "cam" computes CAM's loss without the 2D
                decoder (stage 2 needs the 2D visual features, not 2D scores); ("2d", "3d") with
                use_cam also returns cam_loss.
            backbone_features: cached output of `backbone_features(points)`, or None to compute.

        Returns:
            dict with "score3d" [B, N] (if "3d"), "score2d" [B, 12, H, W] (if "2d"), "cam_loss"
            scalar (if use_cam and the 3D branch runs together with "2d" or "cam"), and the GAFM
            weights "gafm3d" [B, 3] / "gafm2d" [B*12, 3] when GAFM is on.
        """
        self._check_points(points)
        B = points.shape[0]
        branches = tuple(branches)
        unknown = [b for b in branches if b not in BRANCHES]
        if unknown or not branches:
            raise ValueError(f"branches must be a non-empty subset of {BRANCHES}, got {branches}")
        for name, texts in (("questions", questions), ("object_classes", object_classes)):
            if isinstance(texts, str) or len(texts) != B:
                raise ValueError(f"{name} must be a list of {B} strings (one per cloud)")
            if any(not isinstance(t, str) or not t.strip() for t in texts):
                raise ValueError(f"{name} must not contain empty strings")
        needs_2d = "2d" in branches or ("cam" in branches)
        if needs_2d and not self.config.use_2d:
            raise ValueError(f"branches {branches} need the 2D branch, but config.use_2d=False")
        if "cam" in branches and (self.cam is None or "3d" not in branches):
            raise ValueError("branch 'cam' needs config.use_cam=True and the '3d' branch")
        out: dict = {}
        # Question-free work (PointNet++, CAM) runs once per distinct cloud of the batch.
        clouds = DistinctClouds.of(points)
        cloud_features = None
        if "3d" in branches:
            out["score3d"], cloud_features, w3 = self._forward_3d(clouds, list(questions))
            if w3 is not None:
                out["gafm3d"] = w3
        if needs_2d:
            feats = backbone_features if backbone_features is not None else self.backbone_features(points)
            self._check_backbone_features(feats, B)
            grid = None
            if "2d" in branches:
                grid, w2 = self._fuse_2d(feats)
                out["score2d"] = self._decode_2d(grid, list(questions), list(object_classes))
                if w2 is not None:
                    out["gafm2d"] = w2
            if self.cam is not None and cloud_features is not None:
                # CAM reads no question: the 2D features of the distinct clouds suffice.
                if grid is None:
                    grid, _ = self._fuse_2d(feats if clouds.all_distinct else self._view_rows(feats, clouds.first))
                elif not clouds.all_distinct:
                    grid = self._view_rows([grid], clouds.first)[0]
                out["cam_loss"] = self.cam(clouds.points, cloud_features, grid)
        return out

    def _view_rows(self, feats: Sequence[Tensor], samples: Tensor) -> list:
        """The per-view rows [B*V, ...] of the given samples only: [len(samples)*V, ...] each."""
        V = self.config.num_views
        out = []
        for f in feats:
            rows = (samples.to(f.device)[:, None] * V + torch.arange(V, device=f.device)).flatten()
            out.append(f[rows])
        return out

    def _forward_3d(self, clouds: DistinctClouds, questions: list[str]):
        """The 3D branch.

        Returns:
            (scores [B, N] in (0, 1), per-point features of the distinct clouds [U, N, out_dim],
             GAFM weights [B, 3] or None).
        """
        points = clouds.points
        device = points.device
        hidden, mask = self.text_encoder.encode_hidden(questions)
        text = self.text_proj3d(hidden.to(device), mask.to(device))
        mask = mask.to(device)
        geometry = self.geometry_cache.get(points, self.pointnet.geometry)
        pn = self.pointnet(points, geometry)  # per distinct cloud
        # per level: 3-NN of every point among the level's centroids (per cloud: the question cannot
        # change them), and the text-aligned features [B, S_l, D] (alignment per scale)
        neighbours = list(geometry.level_neighbours)
        aligned = [align(text, mask, clouds.per_sample(proj(feat)))
                   for (_, feat), proj, align in zip(pn["levels"], self.level_proj3d, self.align3d)]
        if self.gafm3d is not None:
            # GAFM's pool of each level interpolated to every point, taken at the level's own points.
            pooled = []
            for (idx, w), a in zip(neighbours, aligned):
                columns = clouds.per_sample(interpolation_column_weights(idx, w, a.shape[1]))  # [B, S_l]
                pooled.append(torch.bmm(columns[:, None].to(a.dtype), a)[:, 0])
            weights = level_weights = self.gafm3d.gate.from_pooled(pooled)
        else:  # the last level alone
            weights, level_weights = None, aligned[-1].new_ones(len(questions), 1)
            neighbours, aligned = neighbours[-1:], aligned[-1:]
        neighbours = [(clouds.per_sample(idx), clouds.per_sample(w)) for idx, w in neighbours]
        # LN(point projection + fused levels), the per-cloud projection added inside the same lookup
        fused = multi_level_interpolate(neighbours, aligned, level_weights,
                                        base=self.point_proj3d(pn["point_features"]), base_index=clouds.inverse)
        enhanced = self.norm3d(fused)  # [B, N, D]
        sentence = None
        if self.sentence3d is not None:
            sentence = self.sentence3d(hidden.to(device), mask)
            enhanced = self.film3d(enhanced, sentence)
        logits = self.decoder3d(text, mask, enhanced, sentence)
        return torch.sigmoid(logits), pn["point_features"], weights

    def _check_backbone_features(self, feats: Sequence[Tensor], B: int) -> None:
        V = self.config.num_views
        if isinstance(feats, Tensor) or len(feats) != len(self.level_proj2d):
            count = "a Tensor" if isinstance(feats, Tensor) else len(feats)
            raise ValueError(f"backbone_features must hold {len(self.level_proj2d)} levels, got {count}")
        for i, (f, ch) in enumerate(zip(feats, self.backbone.level_channels)):
            if not isinstance(f, Tensor) or f.dim() != 4 or f.shape[0] != B * V or f.shape[1] != ch:
                shape = tuple(f.shape) if isinstance(f, Tensor) else type(f).__name__
                raise ValueError(f"backbone_features[{i}] must be [B*{V}={B * V}, {ch}, h, w], got {shape}; "
                                 f"recompute it with model.backbone_features(points)")

    def _fuse_2d(self, feats: Sequence[Tensor]):
        """The 2D levels (checked by _check_backbone_features) fused on one grid: [M, D, s, s]."""
        feats = list(feats)
        device = self.level_norm2d.weight.device
        size = self.config.grid2d or feats[0].shape[-1]
        levels = []
        for f, proj in zip(feats, self.level_proj2d):
            g = proj(f.to(device).float())
            if g.shape[-1] != size or g.shape[-2] != size:
                g = F.interpolate(g, size=(size, size), mode="bilinear", align_corners=False)
            levels.append(self.level_norm2d(g.flatten(2).transpose(1, 2)))  # [B*V, size*size, D]
        if self.gafm2d is not None:
            fused, weights = self.gafm2d(levels)
        else:
            fused, weights = levels[-1], None
        grid = fused.transpose(1, 2).reshape(fused.shape[0], -1, size, size)  # [B*V, D, s, s]
        return grid, weights

    def view_prompts(self, questions: list[str], object_classes: list[str]) -> list[str]:
        """The B*12 prompts of the 2D branch, object-major, in geal.render's view order."""
        from geal.render import camera_rig

        views = camera_rig().view_names
        return [PROMPT_2D.format(object=obj, view=view, question=q)
                for q, obj in zip(questions, object_classes) for view in views]

    def _decode_2d(self, grid: Tensor, questions: list[str], object_classes: list[str]) -> Tensor:
        B, V, S = len(questions), self.config.num_views, self.config.image_size
        prompts = self.view_prompts(questions, object_classes)
        hidden, mask = self.text_encoder.encode_hidden(prompts)
        hidden, mask = hidden.to(grid.device), mask.to(grid.device)
        text = self.text_proj2d(hidden, mask)
        visual = grid.flatten(2).transpose(1, 2)  # [B*V, s*s, D]
        aligned = self.align2d(text, mask, visual)
        sentence = None
        if self.sentence2d is not None:
            sentence = self.sentence2d(hidden, mask)
            aligned = self.film2d(aligned, sentence)
        logits = self.decoder2d(text, mask, aligned, sentence)  # [B*V, s*s]
        logits = logits.reshape(-1, 1, grid.shape[-2], grid.shape[-1])
        logits = F.interpolate(logits, size=(S, S), mode="bilinear", align_corners=False)
        return torch.sigmoid(logits).reshape(B, V, S, S)
