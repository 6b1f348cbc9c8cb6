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
- ``no_anchor`` (w/o pixel anchor): the position network's ridge base maps the body image to the garment
  image itself instead of to the residual over the posed-body pixel plus its mean offset
  (``model.base_anchor``); under a config without the anchor it equals ours.
"""

from __future__ import annotations

from skinfree.errors import SkinfreeError

NETWORK_ABLATIONS: dict[str, list[str]] = {
    "no_body_attn": ["model.refine.body_attention=false"],
    "resnet_encoder": ["model.encoder.arch=resnet50"],
    "template_base": ["model.base=template", "model.base_anchor=false"],
    "no_anchor": ["model.base_anchor=false"],
}


def ablation_overrides(name: str) -> list[str]:
    """The TrainConfig overrides of network ablation ``name`` (see :data:`NETWORK_ABLATIONS`)."""
    if name not in NETWORK_ABLATIONS:
        raise SkinfreeError(f"unknown network ablation {name!r} (available: {', '.join(NETWORK_ABLATIONS)})")
    return list(NETWORK_ABLATIONS[name])
