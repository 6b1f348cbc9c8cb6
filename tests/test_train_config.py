"""Config dataclasses, YAML files and overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from skinfree.config import config_to_dict, load_config, read_config, save_config
from skinfree.errors import SkinfreeError
from skinfree.train.config import TrainConfig, make_train_config, paper_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_yaml_files_match_the_presets():
    assert load_config(TrainConfig, CONFIGS / "cpu.yaml") == TrainConfig()
    paper = load_config(TrainConfig, CONFIGS / "paper.yaml")
    assert paper == paper_config()
    assert make_train_config("paper") == paper
    # The paper's numbers (§4.1).
    assert paper.render.image_size == 256
    assert paper.model.encoder.timm_name == "vit_small_patch16_224" and paper.model.encoder.patch_size in (None, 16)
    assert paper.model.encoder.trainable_blocks == 2
    assert paper.model.refine.num_blocks == 4 and paper.model.refine.body_attention
    assert paper.optim.lr == 1e-4 and paper.optim.schedule == "constant"
    assert paper.iterations == 100_000


def test_paper_network_is_dino_vit_s16():
    from skinfree.model import TransferNet

    net = TransferNet(paper_config().model, 256, load_pretrained=False)
    vit = net.encoder.vit
    assert (vit.embed_dim, len(vit.blocks), vit.blocks[0].attn.num_heads) == (384, 12, 6)
    assert vit.patch_embed.patch_size == (16, 16) and vit.pos_embed.shape == (1, 257, 384)
    assert net.grid == 16


def test_overrides_and_types(tmp_path):
    cfg = make_train_config(None, ["optim.lr=3e-4", "model.encoder.depth=2", "data.val_split=null",
                                   "optim.betas=[0.8, 0.9]", "max_minutes=1.5"])
    assert cfg.optim.lr == 3e-4 and cfg.model.encoder.depth == 2 and cfg.data.val_split is None
    assert cfg.optim.betas == (0.8, 0.9) and cfg.max_minutes == 1.5
    with pytest.raises(SkinfreeError, match="unknown config key 'optim.learning_rate'"):
        make_train_config(None, ["optim.learning_rate=1"])
    with pytest.raises(SkinfreeError, match="unknown config key 'modle'"):
        make_train_config(None, ["modle.image_size=32"])
    with pytest.raises(SkinfreeError, match="'iterations': expected an integer"):
        make_train_config(None, ["iterations=lots"])
    with pytest.raises(SkinfreeError, match="'model.encoder.arch'.*one of"):
        make_train_config(None, ["model.encoder.arch=vgg"])
    with pytest.raises(SkinfreeError, match="key.sub=value"):
        make_train_config(None, ["iterations"])
    y = tmp_path / "c.yaml"
    y.write_text("model:\n  image_size: 32\n  encoder:\n    depht: 3\n")
    with pytest.raises(SkinfreeError, match="unknown config key 'model.encoder.depht'"):
        make_train_config(y)
    y.write_text("model: [1, 2\n")
    with pytest.raises(SkinfreeError, match="not valid YAML"):
        make_train_config(y)
    with pytest.raises(SkinfreeError, match="neither a file nor a preset"):
        make_train_config(tmp_path / "missing.yaml")
    with pytest.raises(SkinfreeError, match="not a multiple"):
        make_train_config(None, ["render.image_size=36"])


def test_save_and_read_round_trip(tmp_path):
    cfg = make_train_config("paper", ["seed=3"])
    for name in ("c.json", "c.yaml"):
        save_config(cfg, tmp_path / name)
        assert read_config(TrainConfig, tmp_path / name) == cfg
    assert config_to_dict(cfg)["model"]["refine"]["num_blocks"] == 4


def test_identity_leaves_out_added_keys_at_their_old_value():
    from skinfree.train.config import identity_dict, make_train_config

    plain = identity_dict(make_train_config("cpu"))
    assert "cross_pos" not in plain["model"]["refine"]
    assert identity_dict(make_train_config("cpu", ["model.refine.cross_pos=true"]))["model"]["refine"]["cross_pos"]


#: The settings of a run's identity when the benchmark's models were first trained. A setting added since
#: must go into ADDED_KEYS with the value every earlier run had, or all trained image baselines look stale.
_RECORDED_KEYS = {
    "batch_size", "ckpt_every", "data.cache", "data.num_workers", "data.templates", "data.train_max_frames",
    "data.val_max_frames", "data.val_split", "device", "iterations", "log_every", "max_minutes", "model.base",
    "model.base_components", "model.base_lambda", "model.decoder.channels", "model.decoder.groups",
    "model.decoder.min_channels", "model.decoder.res_blocks", "model.encoder.arch", "model.encoder.depth",
    "model.encoder.embed_dim", "model.encoder.input_norm", "model.encoder.num_heads", "model.encoder.patch_size",
    "model.encoder.resnet_dim", "model.encoder.timm_name", "model.encoder.trainable_blocks", "model.encoder.weights",
    "model.image_size", "model.refine.body_attention", "model.refine.mlp_ratio", "model.refine.num_blocks",
    "model.refine.num_heads", "model.separate_body_encoder", "optim.betas", "optim.grad_clip", "optim.lr",
    "optim.min_lr_ratio", "optim.schedule", "optim.warmup_steps", "optim.weight_decay", "precision", "seed",
    "threads", "val_every"}


def _flat(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, prefix + k + ".")
        else:
            yield prefix + k


def test_a_new_setting_at_its_old_value_keeps_run_identities():
    from skinfree.train.config import identity_dict, make_train_config

    # the CPU config anchors, adds the kernel, weighs by the garment's bones, scales the residual, cross-fits the
    # base and has a pixel path since; the runs of then did none
    old_defaults = ["model.base_anchor=false", "model.base_kernel=0", "model.base_kernel_rank=0",
                    "model.base_garment_bones=false", "model.residual_scale=1.0", "model.base_crossfit=0",
                    "model.decoder.skip_channels=0"]
    new = set(_flat(identity_dict(make_train_config("cpu", old_defaults)))) - _RECORDED_KEYS
    assert not new, f"settings {sorted(new)} are new: add them to ADDED_KEYS with the value earlier runs had"
    assert identity_dict(make_train_config("cpu"))["model"]["base_anchor"] is True  # another value counts
    assert identity_dict(make_train_config("cpu"))["model"]["base_kernel"] == 10.0
    assert identity_dict(make_train_config("cpu"))["model"]["base_history"] == [3, 9]


def test_a_run_saved_before_a_setting_existed_reads_as_its_old_value():
    # a saved config lacks the keys added after it: they take the dataclass default, which must be the value
    # those runs had (else a changed run looks unchanged, or an unchanged one stale)
    from skinfree.config import config_from_dict, config_to_dict
    from skinfree.train.config import ADDED_KEYS

    saved = config_to_dict(make_train_config("cpu"))
    for key in ADDED_KEYS:
        *path, last = key.split(".")
        node = saved
        for p in path:
            node = node[p]
        node.pop(last)
    read = config_to_dict(config_from_dict(TrainConfig, saved))
    for key, old in ADDED_KEYS.items():
        node = read
        for p in key.split("."):
            node = node[p]
        assert node == old, f"{key}: a run saved without it reads as {node!r}, but earlier runs had {old!r}"


def test_a_setting_that_changes_nothing_is_no_difference():
    from skinfree.train.config import config_differences, identity_dict

    lin = make_train_config("cpu", ["model.base_kernel=0"])  # the CPU config's kernel rank rides along
    assert config_differences(lin, make_train_config("cpu", ["model.base_kernel=0", "model.base_kernel_rank=0"])) == []
    assert "base_kernel_rank" not in identity_dict(lin)["model"]
    assert config_differences(make_train_config("cpu"), make_train_config("cpu", ["model.base_kernel_rank=0"])) == [
        "model.base_kernel_rank"]
    assert config_differences(lin, make_train_config("cpu")) == ["model.base_history", "model.base_kernel",
                                                                 "model.base_kernel_rank"]
    assert config_differences(lin, make_train_config("cpu", ["model.base_kernel=0", "model.base_history=[3, 9]"])) == []
    assert config_differences(make_train_config("cpu"), make_train_config("cpu", ["model.base_history=[]"])) == [
        "model.base_history"]


def test_the_image_size_is_a_render_setting_and_old_runs_still_read(tmp_path):
    # it moved from model.image_size: files, overrides and runs written with the old key read the same, run
    # identities (digests of trained baselines) keep the old layout, and giving both keys is refused
    from skinfree.config import config_from_dict, config_to_dict
    from skinfree.train.config import config_differences, identity_dict

    new = make_train_config("cpu", ["render.image_size=32"])
    assert new.render.image_size == 32 and not hasattr(new.model, "image_size")
    assert make_train_config("cpu", ["model.image_size=32"]) == new
    saved = config_to_dict(new)
    saved["model"]["image_size"] = saved.pop("render")["image_size"]  # a config.json of before the move
    assert config_from_dict(TrainConfig, saved) == new
    y = tmp_path / "old.yaml"
    y.write_text("model:\n  image_size: 32\n")
    assert make_train_config(y) == new
    ident = identity_dict(new)
    assert ident["model"]["image_size"] == 32 and "render" not in ident  # framing at its default: no new keys
    framed = identity_dict(make_train_config("cpu", ["render.image_size=32", "render.fov_deg=40"]))
    assert framed["render"] == {"fov_deg": 40.0}
    assert config_differences(new, make_train_config("cpu", ["render.image_size=64"])) == ["render.image_size"]
    y.write_text("model:\n  image_size: 32\nrender:\n  image_size: 64\n")
    with pytest.raises(SkinfreeError, match="one setting"):
        make_train_config(y)
    with pytest.raises(SkinfreeError, match="render.fov_deg must be in"):
        make_train_config("cpu", ["render.fov_deg=0"])


def test_a_removed_setting_reads_at_its_old_default_and_is_refused_at_any_other(tmp_path):
    # runs and files written before a setting was removed hold it at its default: they read (with a warning) as
    # the config they were, keep their identity, and a benchmark does not judge their models stale; a value that
    # asks for the removed behaviour is refused in one line naming the release
    from skinfree.config import config_from_dict, save_config
    from skinfree.pipeline.benchmark import METHODS, BenchmarkConfig, _stale_settings
    from skinfree.train.config import REMOVED_IN, config_differences, identity_dict

    now = make_train_config("cpu")
    saved = config_to_dict(now)
    saved["model"].update(base_history_linear=0.0, base_side_kernel=0.0, base_side_components=32)
    with pytest.warns(UserWarning, match=f"was removed in skinfree {REMOVED_IN}") as caught:
        old = config_from_dict(TrainConfig, saved)
    assert sorted(str(w.message).split()[1] for w in caught) == [
        "model.base_history_linear", "model.base_side_components", "model.base_side_kernel"]
    assert old == now and identity_dict(old) == identity_dict(now) and config_differences(old, now) == []
    run = tmp_path / "models" / "tshirt" / "ours"
    run.mkdir(parents=True)
    save_config(make_train_config("cpu", ["data.templates=[tshirt]"]), run / "config.json")  # as the benchmark ran it
    (run / "config.json").write_text((run / "config.json").read_text().replace(
        '"base_components"', '"base_side_kernel": 0.0, "base_side_components": 32, "base_components"'))
    cfg = BenchmarkConfig(data=str(tmp_path / "data"), methods=["ours"], iterations=None)
    with pytest.warns(UserWarning, match="removed"):
        assert _stale_settings(METHODS["ours"], "tshirt", run, cfg) == []
    y = tmp_path / "old.yaml"
    y.write_text("model:\n  base_history_linear: 0\n")
    with pytest.warns(UserWarning, match="model.base_history_linear was removed"):
        assert make_train_config(y) == now
    for bad in (["model.base_side_kernel=1"], ["model.base_side_components=3"], ["model.base_history_linear=3"]):
        with pytest.raises(SkinfreeError, match=f"removed in skinfree {REMOVED_IN}") as e:
            make_train_config("cpu", bad)
        assert bad[0].split("=")[0] in str(e.value) and "\n" not in str(e.value)
