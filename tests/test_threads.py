"""Thread counts: the default fits the free cores, and --threads is honoured by every long-running command."""

import pytest
import torch

from skinfree.cli import main
from skinfree.threads import default_threads, set_threads


@pytest.fixture(autouse=True)
def _restore_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_default_takes_away_busy_cores(monkeypatch):
    monkeypatch.setattr("skinfree.threads.available_cores", lambda: 16)
    monkeypatch.setattr("os.getloadavg", lambda: (0.1, 0.0, 0.0))
    assert default_threads() == 16 and default_threads(jobs=4) == 4
    monkeypatch.setattr("os.getloadavg", lambda: (5.2, 0.0, 0.0))
    assert default_threads() == 11
    monkeypatch.setattr("skinfree.threads.available_cores", lambda: 2)
    monkeypatch.setattr("os.getloadavg", lambda: (1.1, 0.0, 0.0))  # another job on one of two cores
    assert default_threads() == 1
    monkeypatch.setattr("os.getloadavg", lambda: (9.0, 0.0, 0.0))
    assert default_threads() == 1 and default_threads(jobs=2) == 1


def test_set_threads(monkeypatch):
    assert set_threads(1) == 1 and torch.get_num_threads() == 1
    monkeypatch.setattr("skinfree.threads.default_threads", lambda jobs=1: 2)
    assert set_threads(None) == 2 and torch.get_num_threads() == 2


@pytest.mark.parametrize("cmd", [
    ["predict", "--run", "{tmp}/no_run", "--motion", "walk_00", "--out", "{tmp}/p"],
    ["evaluate", "--runs", "{tmp}/no_run", "--data", "{tmp}/no_data", "--out", "{tmp}/r"],
])
def test_commands_honour_threads(cmd, tmp_path):
    """The thread count is set before any work (here the run does not exist, so the command stops there)."""
    args = [a.format(tmp=tmp_path) for a in cmd]
    torch.set_num_threads(2)
    assert main(args + ["--threads", "1"]) == 2
    assert torch.get_num_threads() == 1
    assert main(args + ["--threads", "0"]) == 2


@pytest.mark.slow
def test_demo_and_benchmark_honour_threads(tmp_path, monkeypatch):
    seen = {}

    def fake_demo(*a, **k):
        seen["demo"] = torch.get_num_threads()
        raise SystemExit(0)

    def fake_benchmark(out, cfg, jobs, threads, progress):
        seen["benchmark"] = threads
        raise SystemExit(0)

    monkeypatch.setattr("skinfree.pipeline.demo.run_demo", fake_demo)
    monkeypatch.setattr("skinfree.pipeline.benchmark.run_benchmark", fake_benchmark)
    torch.set_num_threads(2)
    with pytest.raises(SystemExit):
        main(["demo", "--out", str(tmp_path / "d"), "--threads", "1"])
    with pytest.raises(SystemExit):
        main(["benchmark", "--out", str(tmp_path / "b"), "--threads", "3"])
    assert seen == {"demo": 1, "benchmark": 3}


def test_train_takes_threads(tmp_path, monkeypatch):
    """``train --threads N`` is the config's ``threads`` (applied by the trainer); 0 is refused before any work."""
    seen = {}

    def fake_train_run(out, data, config, overrides, **kw):
        seen["overrides"] = list(overrides)
        return out

    monkeypatch.setattr("skinfree.train.run.train_run", fake_train_run)
    args = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "run")]
    assert main(args + ["--threads", "3", "--set", "iterations=5"]) == 0
    assert seen["overrides"] == ["iterations=5", "threads=3"]
    seen.clear()
    assert main(args + ["--threads", "0"]) == 2 and not seen


def test_templates_are_built_on_one_thread(tmp_path):
    """A garment's remeshing follows torch's parallel sums, so the vertex count depended on the thread count
    (the benchmark pants: 4,014 on one thread, 4,017 on two); templates are built on one, whatever the default."""
    from skinfree.data import generate as gen
    from skinfree.data.presets import get_preset

    preset = get_preset("tiny")
    preset.drape_s = 0.0
    seen = []
    real = gen.make_builtin

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    torch.set_num_threads(2)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(gen, "make_builtin", spy)
        gen.build_templates(gen.Plan(preset), tmp_path)
    assert seen and set(seen) == {1}
    assert torch.get_num_threads() == 2
