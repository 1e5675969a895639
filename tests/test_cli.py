import json

import pytest
from PIL import Image

from ego2map.cli import main
from ego2map.scenes import load_scene


def test_generate_then_show(tmp_path, capsys):
    out = tmp_path / "house7"
    assert main(["scene", "generate", "--seed", "7", "--out", str(out), "--rooms", "5"]) == 0
    scene = load_scene(out)
    assert len(scene.regions) == 5 and scene.meta["seed"] == 7
    png = tmp_path / "house7.png"
    assert main(["scene", "show", str(out), "--out", str(png), "--views", "2", "--width", "96"]) == 0
    image = Image.open(png)
    assert image.size[0] > 300 and image.size[1] > 300
    assert "wrote" in capsys.readouterr().out


def test_generate_from_yaml_config(tmp_path):
    cfg = tmp_path / "house.yaml"
    cfg.write_text("rooms: [3, 3]\nclutter: 0.5\nwindows: false\n")
    assert main(["scene", "generate", "--seed", "2", "--out", str(tmp_path / "h"), "--config", str(cfg)]) == 0
    side = json.loads((tmp_path / "h/scene.json").read_text())
    assert side["meta"]["config"]["rooms"] == [3, 3]
    assert not any(o["kind"] == "window" for o in side["meta"]["openings"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["scene", "show", "{tmp}/missing"], "scene file not found"),
        (["scene", "show", "foo:bar"], "use procedural:0-199, hm3d:PATH, mp3d:PATH"),
        (["scene", "generate", "--seed", "1", "--out", "{tmp}/x", "--rooms", "2-3"], "rooms must be"),
        (["scene", "generate", "--seed", "1", "--out", "{tmp}/x", "--set", "colour=red"], "unknown key"),
        (["scene", "generate", "--seed", "1", "--out", "{tmp}/x", "--config", "{tmp}/no.yaml"],
         "config file not found"),
        # Wrong types and values are caught while reading the config, before any work starts.
        (["scene", "generate", "--seed", "1", "--out", "{tmp}/x", "--set", "clutter=abc"], "clutter must be a number"),
        (["scene", "generate", "--seed", "1", "--out", "{tmp}/x", "--set", "rooms=abc"], "a list of 2 integers"),
        (["data", "generate", "--scenes", "procedural:0", "--out", "{tmp}/d", "--set", "view_width=-5"],
         "must be positive"),
        (["data", "generate", "--scenes", "procedural:0", "--out", "{tmp}/d", "--set", "paths.turn_deg=abc"],
         "turn_deg must be a number"),
        (["train", "--data", "{tmp}/d", "--out", "{tmp}/r", "optim.lr=abc"], "lr must be a number"),
    ],
)
def test_bad_input_is_one_line_and_status_2(tmp_path, capsys, argv, message):
    code = main([a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_quick_demo_writes_a_report(tmp_path):
    assert main(["demo", "--quick", "--out", str(tmp_path / "demo")]) == 0
    report = (tmp_path / "demo/report.html").read_text()
    summary = json.loads((tmp_path / "demo/summary.json").read_text())
    assert summary["render_fps_320"] > 0 and len(summary["houses"]) == 1
    assert f'src="{summary["houses"][0]["id"]}.png"' in report
    assert (tmp_path / "demo" / f"{summary['houses'][0]['id']}.png").is_file()
    assert summary["dataset"]["samples"]["train"] > 0 and summary["dataset"]["samples"]["val"] > 0
    for figure in ("data_stats.png", "data_samples.png", "losses.png", "retrievals.png", "heldout.png"):
        assert (tmp_path / "demo" / figure).is_file() and f'src="{figure}"' in report
    evaluation = json.loads((tmp_path / "demo/eval.json").read_text())
    assert set(evaluation["metrics"]) == set(summary["evaluation"]["metrics"])
    assert all(m["value"] is not None for m in evaluation["metrics"].values())
    assert "I→M" in report and (tmp_path / "demo/encoder/encoder.safetensors").is_file()
