import json
import math
from dataclasses import replace

import pytest
import torch

import test_train
from ego2map.cli import main
from ego2map.config import load_config
from ego2map.dataset.inspect import statistics
from ego2map.evaluate import (
    evaluate_checkpoint,
    mean_absolute_error,
    retrieval_accuracy,
    retrieval_top1,
    train_mean_explorable,
)
from ego2map.train.config import TrainConfig
from ego2map.train.data import make_loader
from ego2map.train.loop import Trainer

# The tiny dataset and model of the training tests, shared rather than copied.
data = test_train.data
TINY = test_train.TINY


def _features(n: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(n, 32, generator=torch.Generator().manual_seed(seed))


def test_identical_features_retrieve_perfectly():
    views = _features(512)
    assert retrieval_accuracy(views, views.clone(), 128) == (1.0, 1.0)
    # Cosine similarity, as in training: the long map (5, 10) would win every dot product with view (1, 0).
    assert retrieval_accuracy(torch.tensor([[1.0, 0.0], [0.0, 1.0]]), torch.tensor([[1.0, 0.0], [5.0, 10.0]])) == (
        1.0, 1.0)


def test_unrelated_maps_retrieve_at_chance():
    i2m, m2i = retrieval_accuracy(_features(50 * 128, 1), _features(50 * 128, 2), 128)
    assert 0.25 / 128 < i2m < 3 / 128 and 0.25 / 128 < m2i < 3 / 128


@pytest.mark.parametrize("k", [0, 1, 37, 128])
def test_k_matching_pairs_of_128_give_k_over_128(k):
    views = _features(128)
    # The first k rows keep their maps; the others are shifted by one among themselves (no fixed points).
    order = torch.cat([torch.arange(k), torch.arange(k, 128).roll(1)])
    i2m, m2i = retrieval_accuracy(views, views[order])
    assert i2m == pytest.approx(k / 128) and m2i == pytest.approx(k / 128)


def test_the_two_directions_are_not_confused():
    # Both views lie nearest map 0, so view 1 retrieves the wrong map; each map retrieves its own view.
    views, maps = torch.tensor([[1.0, 0.0], [1.0, 0.2]]), torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    assert retrieval_accuracy(views, maps) == (0.5, 1.0)


def test_top1_indices_count_from_the_start_of_the_rows():
    # Two batches of 3: within each, view j lies on map (j + 1) mod 3; map j's nearest view is then j − 1.
    views = _features(6)
    order = torch.tensor([2, 0, 1, 5, 3, 4])
    i2m, m2i = retrieval_top1(views, views[order], 3)
    assert i2m.tolist() == [1, 2, 0, 4, 5, 3]
    assert m2i.tolist() == order.tolist()
    assert retrieval_top1(views[:5], views[:5], 2)[0].tolist() == [0, 1, 2, 3]  # the fifth row is left out


def test_last_partial_batch_is_left_out():
    views = _features(128 + 50)
    maps = torch.cat([views[:128], _features(50, 3)])  # the partial batch would lower the accuracy
    assert retrieval_accuracy(views, maps, 128) == (1.0, 1.0)
    with pytest.raises(ValueError):
        retrieval_accuracy(views[:100], maps[:100], 128)


def test_errors_are_plain_mean_absolute_differences():
    # Δθ does not wrap: 3.0 against −3.0 is 6 rad apart, not 2π − 6.
    assert mean_absolute_error(torch.tensor([0.5, 3.0, -1.0]), torch.tensor([0.0, -3.0, -1.5])) == pytest.approx(
        (0.5 + 6.0 + 0.5) / 3)
    pred, target = torch.tensor([[1.0, 2.0, 0.0, 4.0], [0.5, 0.5, 0.5, 0.5]]), torch.full((2, 4), 1.0)
    assert mean_absolute_error(pred, target) == pytest.approx((0 + 1 + 1 + 3 + 4 * 0.5) / 8)


def test_train_mean_reads_the_metadata_only(data):
    assert train_mean_explorable(data) == pytest.approx(statistics(data, "train")["explorable"].mean())


@pytest.fixture(scope="module")
def runs(data, tmp_path_factory):
    """Two tiny 2-step runs: every objective, and one without the angular objective."""
    out = tmp_path_factory.mktemp("runs")
    for name, extra in (("full", []), ("no_angle", ["model.objectives=[contrastive, explorable]"])):
        Trainer(load_config(TrainConfig, None, [*TINY, *extra, "steps=2"]), data, out / name).fit(progress=False)
    return out


def test_evaluation_agrees_with_the_models_own_forward(data, runs):
    result = evaluate_checkpoint(runs / "full", data, batch_size=4, device="cpu")
    trainer = Trainer(load_config(TrainConfig, None, [*TINY, "steps=2"]), data, runs / "full")
    assert trainer.resume()
    model = trainer.model.eval()
    abs_angle, abs_dist, acc_i2m, acc_m2i = [], [], [], []
    with torch.no_grad():
        for batch in make_loader(data, "val", replace(trainer.cfg.data, batch_size=4), train=False, drop_last=False):
            out = model(batch)
            abs_angle.append((out["pred_angle"] - batch["angle"]).abs())
            abs_dist.append((out["pred_explorable"] - batch["explorable"]).abs().flatten())
            if len(batch["angle"]) == 4:  # the InfoNCE accuracies of full retrieval batches only
                acc_i2m.append(float(out["acc_i2m"]))
                acc_m2i.append(float(out["acc_m2i"]))
    metrics = {k: m["value"] for k, m in result["metrics"].items()}
    assert metrics["delta_theta"] == pytest.approx(float(torch.cat(abs_angle).mean()), rel=1e-5)
    assert metrics["delta_d"] == pytest.approx(float(torch.cat(abs_dist).mean()), rel=1e-5)
    assert metrics["i2m"] == pytest.approx(100 * sum(acc_i2m) / len(acc_i2m))
    assert metrics["m2i"] == pytest.approx(100 * sum(acc_m2i) / len(acc_m2i))


def test_eval_command_writes_the_table(data, runs, tmp_path, capsys):
    argv = ["eval", "--data", str(data), "--batch-size", "4", "--no-progress", "--device", "cpu"]
    assert main([*argv, "--checkpoint", str(runs / "full")]) == 0
    full = json.loads((runs / "full" / "eval.json").read_text())
    # 10 validation samples: two batches of 4, the last 2 left out.
    assert (full["samples"], full["retrieval_triplets"], full["step"]) == (10, 8, 2)
    assert all(m["value"] is not None and math.isfinite(m["value"]) for m in full["metrics"].values())
    assert full["metrics"]["i2m"]["baseline"] == 25.0 and full["metrics"]["delta_theta"]["paper"] == 0.819
    assert "Δθ (rad)" in capsys.readouterr().out
    # The first batch's retrievals name real validation samples, and the figure shows them.
    keys = [b["key"] for b in make_loader(data, "val", replace(load_config(TrainConfig, None, TINY).data,
                                                                batch_size=4), train=False)]
    first = [k for batch in keys for k in batch][:4]
    assert [r["key"] for r in full["retrieved"]] == first
    assert all(r["map_retrieved"] in first and r["view_retrieved"] in first for r in full["retrieved"])
    assert (runs / "full" / "retrievals.png").stat().st_size > 10_000

    assert main([*argv, "--checkpoint", str(runs / "no_angle"), "--out", str(tmp_path)]) == 0
    partial = json.loads((tmp_path / "eval.json").read_text())
    assert partial["retrieved"] and (tmp_path / "retrievals.png").is_file()
    assert partial["metrics"]["delta_theta"]["value"] is None
    assert partial["metrics"]["delta_theta"]["baseline"] == full["metrics"]["delta_theta"]["baseline"]
    assert partial["metrics"]["delta_d"]["value"] is not None
    row = next(line for line in (tmp_path / "eval.md").read_text().splitlines() if line.startswith("| Δθ"))
    assert row.split("|")[2].strip() == "—"

    # Deterministic: a second evaluation gives the same numbers.
    assert main([*argv, "--checkpoint", str(runs / "full"), "--out", str(tmp_path / "again")]) == 0
    assert json.loads((tmp_path / "again" / "eval.json").read_text())["metrics"] == full["metrics"]


def test_missing_inputs_are_one_line_errors(data, runs, tmp_path, capsys):
    cases = [(["--checkpoint", str(tmp_path / "nowhere"), "--data", str(data)], "no checkpoint"),
             (["--checkpoint", str(runs / "full"), "--data", str(tmp_path / "nodata")], "does not exist"),
             (["--checkpoint", str(runs / "full"), "--data", str(data)], "fewer than one retrieval batch")]
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    cases.append((["--checkpoint", str(tmp_path / "junk.pt"), "--data", str(data)], "is not a checkpoint"))
    for args, message in cases:
        assert main(["eval", *args, "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err
