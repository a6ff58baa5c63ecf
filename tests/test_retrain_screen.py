"""experiments/retrain_screen.py refuses bad input in one sentence, before anything trains."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "screens"))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--airl-set", "{nope"], "--airl-set is not JSON"),
        (["--retrain-set", "[1]"], "--retrain-set must be a JSON object"),
        (["--rewards", "g,bogus"], "--rewards must name some of true, g, f"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--airl-set", '{"no_such_field": 1}'], "unknown training setting"),
        (["--retrain-set", '{"lr": 5}'], "lr must be"),
    ],
)
def test_bad_input_exits_2_with_one_sentence_and_writes_nothing(tmp_path, capsys, argv, message):
    import retrain_screen

    out = tmp_path / "screen.jsonl"
    assert retrain_screen.main(["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()
