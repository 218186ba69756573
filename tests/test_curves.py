"""balance.curves: reads metrics.csv, finds the first step at the target, writes a PNG; bad input is one line."""

import csv

import numpy as np
import pytest

from balance import curves


def _metrics(path, lengths):
    path.mkdir(parents=True, exist_ok=True)
    with open(path / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["iteration", "env_steps", "mean_reward", "mean_episode_length"])
        w.writeheader()
        for i, n in enumerate(lengths):
            w.writerow({"iteration": i, "env_steps": (i + 1) * 1000, "mean_reward": n / 2, "mean_episode_length": n})


def test_curves_report_and_png(tmp_path, capsys):
    _metrics(tmp_path / "a", [10, 500, 960, 990])
    _metrics(tmp_path / "b", [10, 20, float("nan"), 30])
    m = curves.read(tmp_path / "a")
    assert curves.first_reach(m["env_steps"], m["mean_episode_length"], 950) == 3000
    assert curves.first_reach(m["env_steps"], m["mean_episode_length"], 995) is None
    assert np.isnan(curves.read(tmp_path / "b" / "metrics.csv")["mean_episode_length"][2])
    out = tmp_path / "c.png"
    assert curves.main([str(tmp_path / "a"), str(tmp_path / "b"), f"out={out}"]) == 0
    text = capsys.readouterr().out
    assert "a: 0.0 M steps; episode length first >= 950 at 0.0 M" in text and "b:" in text and "never" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_curves_labels_and_title(tmp_path, capsys):
    _metrics(tmp_path / "a", [10, 960])
    out = tmp_path / "c.png"
    assert (
        curves.main(
            [
                str(tmp_path / "a" / "metrics.csv"),
                "labels=['run 5, seed 42 (H100)']",
                "target=900",
                "title='PLS-R: a, b'",
                f"out={out}",
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.startswith("run 5, seed 42 (H100): 0.0 M steps; episode length first >= 900 at")
    assert out.is_file()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{tmp}/missing", "out={tmp}/x.png"], "no metrics.csv at"),
        (["{tmp}/a", "labels=[x,y]", "out={tmp}/x.png"], "2 labels for 1 runs"),
        (["{tmp}/a"], "out= is required: the PNG to write"),
        (["out={tmp}/x.png"], "no run given; usage: python -m balance.curves"),
        (["{tmp}/a", "out={tmp}/x.png", "target=high"], "target='high' is not allowed; it must be a number"),
    ],
)
def test_curves_bad_input(argv, message, tmp_path, capsys):
    _metrics(tmp_path / "a", [1])
    assert curves.main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {message}"), err
    assert not (tmp_path / "x.png").exists()
