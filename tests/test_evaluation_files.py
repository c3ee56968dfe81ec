"""The evaluation's files survive kills and say when nothing was done (issue 26, item 3 in part).

- a last ``episodes.csv`` line cut short by a kill during an append is dropped on the next read,
  so a rerun neither crashes on it nor glues its next row onto it;
- every CSV rewrite is atomic (written beside, renamed over): a failure mid-write keeps the old file;
- ``torchrl-tg-evaluate`` exits non-zero when its runs gave no episode at all.
"""

from __future__ import annotations

import csv

import pytest

from torchrl_tg.evaluation.aggregate import write_csv
from torchrl_tg.evaluation.evaluate import COLUMNS, _append, read_rows


def _row(i: int) -> dict:
    row = dict.fromkeys(COLUMNS, "")
    row.update(run="runs/x/s0", condition="gaussian_std0.01", episode=str(i), **{"return": str(10.0 + i)})
    return row


def test_a_torn_last_line_is_dropped_and_the_next_append_starts_a_line(tmp_path):
    path = tmp_path / "episodes.csv"
    _append(path, [_row(0), _row(1)])
    whole = path.read_bytes()
    path.write_bytes(whole + b"runs/x/s0,ppo,Hop")  # a kill in the middle of the third row
    rows = read_rows(path)
    assert [r["episode"] for r in rows] == ["0", "1"]
    assert path.read_bytes() == whole
    _append(path, [_row(2)])
    assert [r["episode"] for r in read_rows(path)] == ["0", "1", "2"]


def test_a_failed_rewrite_keeps_the_old_file(tmp_path, monkeypatch):
    path = write_csv(tmp_path / "episodes.csv", [_row(0)], COLUMNS)
    before = path.read_bytes()

    def broken(self, rows):
        raise OSError("No space left on device")

    monkeypatch.setattr(csv.DictWriter, "writerows", broken)
    with pytest.raises(OSError, match="No space"):
        write_csv(path, [_row(0), _row(1)], COLUMNS)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes.csv"]


def test_the_cli_exits_non_zero_when_nothing_was_evaluated(tmp_path, capsys):
    from torchrl_tg.evaluation.cli import main

    run = tmp_path / "runs" / "broken"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"not a checkpoint")
    code = main([str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--episodes", "1", "--noise", "gaussian",
                 "--std", "0.01", "--no-figures"])
    err = capsys.readouterr().err
    assert code == 1 and "nothing was evaluated" in err, err
