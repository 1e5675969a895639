"""Every `ego2map` command the README shows runs, as written, with only scale-down options appended.

Commands are read from the README's inline code and code blocks, in order, and run in one scratch folder, so
that later commands find what earlier ones wrote (runs/house7, data/e2m, runs/x …). The appended options only
shrink the work (fewer scenes and viewpoints, a tiny model, two steps); a README command with a flag that no
longer exists, or a path that does not follow from the commands before it, fails here.
"""

import re
import shlex
import shutil
from pathlib import Path

import pytest

import test_train
from ego2map.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY_TRAIN = [*test_train.TINY, "steps=2"]
# Appended per subcommand; argparse lets a repeated option override the README's value.
SMALL = {
    ("scene", "generate"): ["--rooms", "3-4"],
    ("scene", "show"): ["--views", "1", "--width", "64"],
    ("data", "generate"): ["--scenes", "procedural:0", "--val-scenes", "procedural:1000", "--workers", "1",
                           "--no-progress", "--set", "viewpoints.max_points=8", "--set", "view_width=48",
                           "--set", "map_frame_size=32", "--set", "map_turn_deg=90", "--set", "house.rooms=[3, 4]"],
    ("data", "show"): ["--n", "2"],
    ("train",): [*TINY_TRAIN, "--no-progress"],  # overrides first: they must follow the README's own
    ("eval",): ["--batch-size", "2", "--device", "cpu", "--no-progress"],
    ("nav", "episodes"): ["--scenes", "procedural:2000", "--per-scene", "2"],
    ("nav", "compare"): ["--train-scenes", "procedural:1000", "--val-scenes", "procedural:2000", "--train-per-scene",
                         "3", "--val-per-scene", "2", "--no-progress", "--set", "env.image_size=32", "--set",
                         "env.max_steps=40", "--set", "bc.epochs=2", "--set", "n_boot=50"],
}


def readme_commands() -> list[list[str]]:
    """The ``ego2map …`` commands of the README's command tables and code blocks, as argument lists, with the
    optional ``[…]`` groups that follow a space dropped (``=[a, b]`` values stay); a command named in running
    text refers to one of these."""
    text = (ROOT / "README.md").read_text()
    blocks = "\n".join(re.findall(r"^```\w*\n(.*?)^```", text, flags=re.M | re.S))
    found = re.findall(r"^\| `(ego2map [^`]+)`", text, flags=re.M) + re.findall(r"^(ego2map .+)$", blocks, flags=re.M)
    order = sorted(set(found), key=text.index)
    commands = []
    for line in order:
        line = re.sub(r"\s+\[[^\]]*\]", "", line.split("#")[0]).strip()
        args = shlex.split(line)[1:]
        if len(args) >= 1 and not args[0].startswith("-"):
            commands.append(args)
    return commands


def _key(args: list[str]) -> tuple[str, ...]:
    return tuple(args[:2]) if args[0] in ("scene", "data", "nav") else (args[0],)


def test_the_readme_shows_the_main_commands():
    keys = {_key(c) for c in readme_commands()}
    assert {("demo",), ("scene", "generate"), ("data", "generate"), ("train",), ("eval",), ("export",),
            ("nav", "compare")} <= keys


def test_every_readme_command_runs(tmp_path, monkeypatch, capsys):
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    ran = []
    for args in readme_commands():
        key = _key(args)
        if key == ("demo",):
            # Its full size takes minutes; the quick one writes the same files, its data under data-quick.
            args = [*args, "--quick"]
        args = [a.replace("runs/demo/data", "runs/demo/data-quick") for a in args]
        code = main([*args, *SMALL.get(key, [])])
        assert code == 0, f"README command failed: ego2map {shlex.join(args)}\n{capsys.readouterr().err}"
        ran.append(key)
    assert ("export",) in ran and Path("encoders/e2m-small/encoder.json").is_file()
    assert ("nav", "compare") in ran and Path("runs/nav/table.json").is_file()


@pytest.mark.parametrize("script", ["scripts/demo", "scripts/test"])
def test_the_two_readme_scripts_are_what_ci_runs(script):
    assert f"`{script}`" in (ROOT / "README.md").read_text() or f"{script} " in (ROOT / "README.md").read_text()
    assert f"bash {script}" in (ROOT / ".ci/run").read_text()
