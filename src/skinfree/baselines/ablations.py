"""Network ablations of the image-transfer model (paper "Study on Image Transfer"): configurations only.

Each is a list of :class:`~skinfree.train.config.TrainConfig` overrides applied on top of whichever
training config our method uses (``skinfree train --config cpu ... model.refine.body_attention=false``),
so the ablated model trains and is evaluated exactly like ours:

- ``no_body_attn`` (w/o Body Attn.): body features are added to the garment features instead of being
  cross-attended to.
- ``resnet_encoder`` (ResNet Encoder): a ResNet-50 (stride-16 features projected to tokens) replaces the
  DINO ViT encoder.
- ``template_base`` (w/o ridge base): the decoder's residual is added to the template image, as in the paper,
  instead of the CPU config's ridge map of the posed-body image (:mod:`skinfree.model.linear_base`); under a
  config that already uses the template (``paper``) it equals ours.
- ``no_kernel`` (linear ridge base): the ridge base is linear in the body image's components, without the
  Gaussian kernel (``model.base_kernel``); under a config without the kernel it equals ours.
- ``no_anchor`` (plain ridge base): neither the kernel nor the pixel anchor: the ridge base maps the body
  image linearly to the garment image itself instead of to the residual over the posed-body pixel plus its
  mean offset (``model.base_anchor``). Against ``no_kernel`` it measures the anchor.
- ``no_history`` (current frame only): the position base's kernel sees the body of the current frame only,
  not its change since 3 and 9 frames before (``model.base_history``).
- ``no_anchor_gain`` (anchor without gain): every garment pixel follows its body pixel one for one, instead of
  a loose garment's pixels following it by a factor fitted on the training frames, half-way between one and
  the least-squares factor (``model.base_anchor_gain``); on tight garments it equals ours.
- ``anchor_gain_all`` (anchor gain on every garment): the gain applies to tight garments too
  (``model.base_anchor_gain_loose_only=false``); on loose garments it equals ours.
- ``no_garment_bones`` (ridge base on every body pixel): the ridge base's components weigh every body pixel
  alike instead of by the share of its skinning on the bones that carry the garment
  (``model.base_garment_bones``); on a garment every bone carries (the skirt) it equals ours.
- ``components_32`` (ridge base on 32 components): the ridge base reads 32 principal components of the body
  image instead of 128 (``model.base_components``), the previous CPU default.
"""

from __future__ import annotations

from skinfree.errors import SkinfreeError

NETWORK_ABLATIONS: dict[str, list[str]] = {
    "no_body_attn": ["model.refine.body_attention=false"],
    "resnet_encoder": ["model.encoder.arch=resnet50"],
    "template_base": ["model.base=template", "model.base_anchor=false", "model.base_kernel=0",
                      "model.decoder.skip_channels=0", "model.residual_scale=1.0"],
    "no_kernel": ["model.base_kernel=0"],
    "no_anchor": ["model.base_anchor=false", "model.base_kernel=0"],
    "no_history": ["model.base_history=[]"],
    "no_anchor_gain": ["model.base_anchor_gain=0"],
    "anchor_gain_all": ["model.base_anchor_gain_loose_only=false"],
    "no_garment_bones": ["model.base_garment_bones=false"],
    "components_32": ["model.base_components=32"],
}


def ablation_overrides(name: str) -> list[str]:
    """The TrainConfig overrides of network ablation ``name`` (see :data:`NETWORK_ABLATIONS`)."""
    if name not in NETWORK_ABLATIONS:
        raise SkinfreeError(f"unknown network ablation {name!r} (available: {', '.join(NETWORK_ABLATIONS)})")
    return list(NETWORK_ABLATIONS[name])
