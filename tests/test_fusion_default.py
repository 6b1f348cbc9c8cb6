"""One fusion default: every command, our predictor, the image baselines and the benchmark start from
``DEFAULT_PRESET``; the paper's stages stay one flag away and make up the fusion ablation."""

from pathlib import Path

from skinfree.baselines.image_base import ImageVariantConfig
from skinfree.cli.main import build_parser
from skinfree.eval.methods import FUSION_ABLATION, Method, fusion_ablation_methods
from skinfree.fusion.fuse import DEFAULT_PRESET, FusionConfig


def test_the_default_is_the_fast_fusion_everywhere():
    assert DEFAULT_PRESET == "fast"
    assert FusionConfig.from_spec(None).mode == "fast"
    assert Method("m", "ours", Path("run"), "ours").fusion_config() == FusionConfig.preset(DEFAULT_PRESET)
    assert ImageVariantConfig().fusion_config() == FusionConfig.preset(DEFAULT_PRESET)
    p = build_parser()
    for argv in (["predict", "--run", "r", "--motion", "walk", "--out", "o"], ["evaluate", "--data", "d", "--out", "o", "--runs", "r"]):
        a = p.parse_args(argv)
        assert FusionConfig.from_spec(a.fusion).mode == "fast", argv
        assert FusionConfig.from_spec(p.parse_args([*argv, "--fusion", "full"]).fusion).mode == "paper"


def test_the_fusion_ablation_lists_the_paper_stages_and_not_the_main_row():
    m = Method("ours", "ours", Path("run"), "ours")
    assert [x.fusion for x in fusion_ablation_methods(m)] == list(FUSION_ABLATION)
    assert FUSION_ABLATION[-1] == "full"
    paper = Method("ours", "ours", Path("run"), "ours", fusion="full")
    assert [x.fusion for x in fusion_ablation_methods(paper)] == [*FUSION_ABLATION[:-1], "fast"]
    assert [x.label for x in fusion_ablation_methods(m)][-1] == "ours [full]"
