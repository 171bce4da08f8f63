import json

from betweener.cli import main
from betweener.models.registry import DEFAULT_CHECKPOINT, load_model, save_checkpoint
from betweener.models.skel_betweener import ModelConfig, SkelBetweener
from betweener.training.train import TrainConfig


def test_bench_json_has_every_figure(tmp_path, capsys):
    _, sk, _ = load_model(DEFAULT_CHECKPOINT)
    net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8), sk.parents, sk.feet)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, net, sk, TrainConfig())
    assert main(["bench", "--json", "--runs", "3", "--checkpoint", str(path)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"hardware", "regenerate", "eager", "websocket", "exact_post_pass"}
    assert res["exact_post_pass"]["30"]["without_ms"] > 0
    for name in ("regenerate", "eager"):
        assert set(res[name]) == {"30", "60", "120", "240"}  # 240: two keyframes, one coarse-to-fine window
    for fig in [*res["regenerate"].values(), *res["eager"].values(), res["websocket"]["30"]]:
        assert 0 < fig["median_ms"] <= fig["p95_ms"]
