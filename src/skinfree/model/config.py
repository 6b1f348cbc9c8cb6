"""Configuration of the image transfer networks f_p and f_n (paper §3.2)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from skinfree.errors import SkinfreeError


@dataclass
class EncoderConfig:
    """Image feature encoder shared in design by the garment and body branches.

    Attributes:
        arch: ``"vit"`` (DINO's ViT through timm) or ``"resnet50"`` (the paper's encoder ablation).
        timm_name: timm architecture the ViT is built from (``vit_small_patch16_224`` is DINO ViT-S/16,
            ``vit_tiny_patch16_224`` DINO ViT-Ti); the image size always comes from the run's ``render.image_size``.
        patch_size, embed_dim, depth, num_heads: override the timm architecture's values (None: keep).
        weights: local file of pretrained weights (DINO's or timm's layout, .pth or .safetensors);
            None starts from random init.
        trainable_blocks: how many of the last transformer blocks (ResNet: bottleneck blocks) are
            trained, with the final norm; -1 trains the whole encoder. The paper trains the last two.
        input_norm: ``"imagenet"`` maps [0,1] images with ImageNet's mean/std, as DINO was trained.
        resnet_dim: token width the ResNet's stride-16 features are projected to.
    """

    arch: Literal["vit", "resnet50"] = "vit"
    timm_name: str = "vit_small_patch16_224"
    patch_size: int | None = None
    embed_dim: int | None = None
    depth: int | None = None
    num_heads: int | None = None
    weights: str | None = None
    trainable_blocks: int = 2
    input_norm: Literal["imagenet", "none"] = "imagenet"
    resnet_dim: int = 384


@dataclass
class RefineConfig:
    """Pose-conditioned feature refinement: K blocks of cross-attention, self-attention, MLP.

    Attributes:
        num_blocks: K (the paper uses 4).
        num_heads: attention heads (must divide the encoder's token width).
        mlp_ratio: MLP hidden width over token width.
        body_attention: True: garment tokens cross-attend to body tokens (the paper); False: body
            features are added to garment features instead (the "w/o Body Attn." ablation).
        cross_pos: add a fixed 2D sin-cos code of each token's grid cell to the cross-attention queries
            and keys (not the values). Garment and body images share cameras, so the body token that
            matters most sits at the same cell; the code makes that easy to find from the first step.
            Not in the paper (off): its DINO features carry their position from pretraining.
    """

    num_blocks: int = 4
    num_heads: int = 6
    mlp_ratio: float = 4.0
    body_attention: bool = True
    cross_pos: bool = False


@dataclass
class DecoderConfig:
    """Image decoder: residual 3x3 conv blocks on the token grid, then x2 transposed convolutions.

    Attributes:
        channels: width at the token grid; halved after each upsampling, never below ``min_channels``.
        res_blocks: residual blocks at the token grid.
        min_channels: narrowest width of the upsampling path.
        groups: GroupNorm groups (batch-independent, so data-parallel runs match single-process ones).
        skip_channels: width of a full-resolution path from the pixel-aligned inputs (template, posed body and
            base images, and the body's and base's offsets from the template in units of their training RMS)
            into the decoder's last stage (0: none, the paper's decoder sees the tokens only). Without it the
            network learns the mean residual and little else (docs/findings.md, networks).
    """

    channels: int = 256
    res_blocks: int = 2
    min_channels: int = 32
    groups: int = 8
    skip_channels: int = 0


@dataclass
class ModelConfig:
    """One transfer network (f_p or f_n: both share this architecture). The defaults are the paper's
    network (DINO ViT-S/16 at 256x256 with its last two blocks trained, K=4); the CPU training default
    is :func:`cpu_model_config`.

    Attributes:
        separate_body_encoder: False shares one encoder between garment and body images.
        base: what the decoder's residual is added to: ``"template"`` (the paper) or ``"ridge"``, a
            closed-form ridge map from the posed-body image to the garment image fitted on the training
            frames before training (beyond the paper; :mod:`skinfree.model.linear_base`).
        base_components: principal components of the body images the ridge base uses.
        base_lambda: ridge damping relative to the mean component variance.
        base_anchor: the ridge fits the residual over a pixel-aligned anchor (a posed-body pixel of the same
            view plus its mean training offset) instead of the image itself (beyond the paper; needs
            ``base: ridge``). Position network only: the normal network keeps the plain ridge.
        base_anchor_fill: with ``base_anchor``, a garment pixel the rest body does not cover follows the
            nearest covered body pixel of its view (False: the template plus its mean offset, which cannot
            follow a lifted leg; see :mod:`skinfree.model.linear_base`).
        base_anchor_gain: with ``base_anchor``, how far each garment pixel follows its body pixel by a factor
            fitted per pixel and channel on the training frames instead of one for one (0: one for one, 1: the
            least-squares factor; beyond the paper).
        base_anchor_gain_loose_only: the gain applies to loose garments only (skirt, dress: a hem hangs off
            the body and moves less than it); a tight garment's pixels keep following the skin one for one.
        base_kernel: weight of a Gaussian kernel on the body image's components beside the linear one, so
            the ridge base becomes a kernel ridge (beyond the paper; 0: linear). Relative to the linear
            kernel's mean diagonal; needs ``base: ridge``.
        base_kernel_width: the Gaussian's width, a multiple of the median squared distance between the
            training frames' components.
        base_kernel_rank: the Gaussian part's outputs are kept in this many main directions (0: all), so
            its stored weights are (frames + pixels) x rank instead of frames x pixels.
        base_history: lags in frames, e.g. ``[3, 9]``: the position base's Gaussian part also sees how the body
            image's components changed since that many frames before (the clip's first frame where there are
            fewer), so it can tell a swing from a pose (beyond the paper; empty: the current frame only). The
            linear part keeps to the current frame; without ``base_kernel`` it has no effect.
        base_garment_bones: the ridge base's components weigh each body pixel by the share of its skinning on
            the bones that carry the garment (nearest-body-vertex skinning), so body parts the garment does not
            follow (a dress's forearms and hands) do not steer it (beyond the paper; with ``base: template``,
            which has no components, it does nothing).
        residual_scale: the decoder's output is multiplied by this before it is added to the base. ``"auto"``:
            the RMS of the training residual (target - base) over the garment's pixels, set when training
            starts; a number: that factor (1.0: the paper). A residual of a few thousandths of an image unit
            asks an output layer started at zero for weights Adam overshoots at every step.
        base_crossfit: with ``base: ridge``, the network trains over each training clip's base predicted by a
            base fitted on the other clips, in this many folds of clips (0: over the base fitted on every
            training frame). A kernel ridge nearly interpolates its own training frames, so its in-sample
            residual is not the residual it leaves on new motion; prediction uses the base fitted on all.
            Inert with ``base: template``.
    """

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    separate_body_encoder: bool = False
    base: Literal["template", "ridge"] = "template"
    base_components: int = 32
    base_lambda: float = 1.0
    base_anchor: bool = False
    base_anchor_fill: bool = True
    base_anchor_gain: float = 0.0
    base_anchor_gain_loose_only: bool = False
    base_kernel: float = 0.0
    base_kernel_width: float = 0.5
    base_kernel_rank: int = 0
    base_history: list[int] = field(default_factory=list)
    base_garment_bones: bool = False
    residual_scale: float | Literal["auto"] = 1.0
    base_crossfit: int = 0

    def history_lags(self) -> list[int]:
        """The lags the position base looks back by: ``base_history`` where the kernel is on, else none."""
        return list(self.base_history) if self.base == "ridge" and self.base_kernel > 0 else []

    def stride(self) -> int | None:
        """Pixels per token side of the encoder (None: the timm architecture's own patch size, checked when
        it is built)."""
        return 16 if self.encoder.arch == "resnet50" else self.encoder.patch_size

    def check_image_size(self, image_size: int) -> None:
        """Raise :class:`SkinfreeError` unless this network can take ``image_size`` px images."""
        if image_size <= 0:
            raise SkinfreeError(f"render.image_size must be positive, got {image_size}")
        stride = self.stride()
        if stride is not None and stride > 0 and image_size % stride:
            raise SkinfreeError(f"render.image_size {image_size} is not a multiple of the encoder stride {stride}")

    def validate(self) -> None:
        """Raise :class:`SkinfreeError` for combinations no network can be built from (the image size is
        the render config's: :meth:`check_image_size`)."""
        stride = self.stride()
        if stride is not None and (stride <= 0 or stride & (stride - 1)):
            raise SkinfreeError(f"model.encoder.patch_size must be a power of two, got {stride}")
        if self.base not in ("template", "ridge"):
            raise SkinfreeError(f"model.base must be template or ridge, got {self.base!r}")
        if self.base_anchor and self.base != "ridge":
            raise SkinfreeError("model.base_anchor needs model.base=ridge (with model.base=template set "
                                "model.base_anchor=false too)")
        if self.base_components < 1 or not self.base_lambda >= 0:
            raise SkinfreeError("model.base_components must be >= 1 and model.base_lambda >= 0")
        if not 0 <= self.base_anchor_gain <= 1:
            raise SkinfreeError(f"model.base_anchor_gain must be in [0, 1], got {self.base_anchor_gain}")
        if not self.base_kernel >= 0 or not self.base_kernel_width > 0 or self.base_kernel_rank < 0:
            raise SkinfreeError("model.base_kernel and base_kernel_rank must be >= 0 and model.base_kernel_width > 0")
        if any(lag < 1 for lag in self.base_history) or len(set(self.base_history)) != len(self.base_history):
            raise SkinfreeError(f"model.base_history must list distinct lags >= 1 frame, got {self.base_history}")
        if self.base_kernel > 0 and self.base != "ridge":
            raise SkinfreeError("model.base_kernel needs model.base=ridge (with model.base=template set "
                                "model.base_kernel=0 too)")
        if not (self.residual_scale == "auto" or (isinstance(self.residual_scale, (int, float))
                                                  and self.residual_scale > 0)):
            raise SkinfreeError(f"model.residual_scale must be 'auto' or a positive number, got "
                                f"{self.residual_scale!r}")
        if self.base_crossfit < 0 or self.base_crossfit == 1:
            raise SkinfreeError(f"model.base_crossfit must be 0 (off) or at least 2 folds, got {self.base_crossfit}")
        if self.decoder.skip_channels < 0 or self.decoder.skip_channels % self.decoder.groups:
            raise SkinfreeError("model.decoder.skip_channels must be 0 or a positive multiple of decoder.groups")
        if self.refine.num_blocks < 0:
            raise SkinfreeError("model.refine.num_blocks must be >= 0")
        if self.decoder.channels % self.decoder.groups or self.decoder.min_channels % self.decoder.groups:
            raise SkinfreeError("model.decoder.channels and min_channels must be multiples of decoder.groups")


def cpu_model_config() -> ModelConfig:
    """A small network that trains in minutes on a CPU: 64x64 images, a 4-block DINO ViT-Ti-width
    encoder with 8x8 patches (64 tokens of width 192), K=2 refinement blocks, and the ridge base (beyond
    the paper: on the demo it took ours from 40.1 to 27.4 mm RMSE, LBS 27.5), anchored for positions
    (benchmark RMSE 9-25 % lower than the plain ridge on dress, pants and t-shirt), with a Gaussian kernel
    beside the linear one (weight 10, chosen by leave-one-clip-out validation on the training clips) that also
    sees the body's change since 3 and 9 frames before (benchmark RMSE: docs/findings.md, ablation ``no_history``),
    on loose garments a per-pixel anchor gain (docs/findings.md, ablation ``no_anchor_gain``), 128 components of the
    body image (32 before: benchmark RMSE 0.3-1.3 mm lower on dress, skirt and pants) weighed by the garment's
    bones (benchmark RMSE 0.7-1.5 mm lower on dress, pants and t-shirt, inert on the skirt; ablations
    ``components_32`` and ``no_garment_bones``)."""
    return ModelConfig(
        encoder=EncoderConfig(timm_name="vit_tiny_patch16_224", patch_size=8, depth=4, trainable_blocks=-1),
        refine=RefineConfig(num_blocks=2, num_heads=3),
        decoder=DecoderConfig(channels=128, skip_channels=32),
        base="ridge",
        base_anchor=True,
        base_kernel=10.0,
        base_kernel_rank=128,
        base_history=[3, 9],
        base_anchor_gain=0.5,
        base_anchor_gain_loose_only=True,
        base_components=128,
        base_garment_bones=True,
        residual_scale="auto",
        base_crossfit=5,
    )
