"""The final files are streamed from the journal: the bytes of the in-memory writer, flat memory, no half file."""

from __future__ import annotations

import math
import sys
import tracemalloc

import numpy as np
import pytest

from hmcpso_dist.body.markers import marker_names, marker_positions
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.errors import ResultError
from hmcpso_dist.formats.trc import TRC_STYLES, TrcWriter
from hmcpso_dist.motion.parametric import make_parametric
from hmcpso_dist.results.folder import FINISH_CHUNK, FrameRecord, ResultFolder, journal_frames

FIRST = 7  # a capture range that does not start at frame 0


def _model():
    return BodySpec.from_model(BodyModel(1.72)).model()


def _journal(path, n_frames: int, model) -> np.ndarray:
    """A journal of ``n_frames`` records (a balancing motion with noise); returns the (n, n_dof) poses."""
    poses = make_parametric("balance", n_frames, fps=60.0, seed=1, model=model)
    poses = poses + np.random.default_rng(0).normal(0.0, 1e-3, poses.shape)
    folder = ResultFolder(path)
    for k, pose in enumerate(poses):
        record = FrameRecord(frame=FIRST + k, pose=pose.tolist(), cost=0.1 * k, evaluations=100 + k)
        # Plain writes: the setup needs the records, not the journal's fsync per frame.
        (folder.journal / f"frame_{FIRST + k:06d}.json").write_text(record.to_json(), encoding="utf-8")
    return poses


def _in_memory_files(model, poses: np.ndarray, frames: np.ndarray, fps: float, marker_set: str,
                     style: str) -> tuple[str, str]:
    """joints.trc and poses.csv as the writer before streaming made them: every frame at once."""
    names = list(marker_names(marker_set))
    positions = marker_positions(model, poses, marker_set)
    rate = str(int(fps)) if float(fps).is_integer() else repr(fps)
    n, m = positions.shape[:2]
    frame_base, time_base = TRC_STYLES[style]
    trc = ["PathFileType\t4\t(X/Y/Z)\tjoints.trc",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{rate}\t{rate}\t{n}\t{m}\tm\t{rate}\t{int(frames[0])}\t{n}",
           "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t\t",
           "\t\t" + "\t".join(f"{axis}{i + 1}" for i in range(m) for axis in "XYZ") + "\t"]
    for index, row in zip(frames.tolist(), positions[..., [1, 2, 0]].reshape(n, 3 * m).tolist()):
        trc.append("\t".join([str(index + frame_base), repr((index + time_base) / fps),
                              *("" if math.isnan(v) else repr(v) for v in row)]))
    csv = [",".join(["frame", "time", *model.dof_names])]
    for index, row in zip(frames.tolist(), poses.tolist()):
        csv.append(",".join([str(index), repr(index / fps), *map(repr, row)]))
    return "\n".join(trc) + "\n", "\n".join(csv) + "\n"


@pytest.mark.parametrize("marker_set, style", [("pose2sim", "pose2sim"), ("joints", "pose2sim-0.8")])
def test_streamed_files_are_the_in_memory_writer_s_bytes(tmp_path, marker_set, style):
    model = _model()
    n_frames = 2 * FINISH_CHUNK + 45  # whole chunks and a part one
    poses = _journal(tmp_path / "r", n_frames, model)
    folder = ResultFolder(tmp_path / "r", resume=True)
    folder.finish(model, folder.iter_journal(), 60.0,
                  {"command": ["test"], "markers": marker_set, "trc_style": style})
    frames = np.arange(FIRST, FIRST + n_frames)
    # The journal's JSON reads back bit-exact, so the old writer's input is these poses.
    trc, csv = _in_memory_files(model, poses, frames, 60.0, marker_set, style)
    assert (tmp_path / "r" / "joints.trc").read_text(encoding="utf-8") == trc
    assert (tmp_path / "r" / "poses.csv").read_text(encoding="utf-8") == csv
    # A list of records, as callers without a journal pass them, gives the same bytes.
    listed = ResultFolder(tmp_path / "listed")
    listed.finish(model, list(folder.iter_journal()), 60.0,
                  {"command": ["test"], "markers": marker_set, "trc_style": style})
    for name in ("joints.trc", "poses.csv", "body.toml", "run.json"):
        assert (tmp_path / "listed" / name).read_bytes() == (tmp_path / "r" / name).read_bytes()


def _finish_peak_bytes(path, model) -> int:
    folder = ResultFolder(path, resume=True)
    tracemalloc.start()
    try:
        folder.finish(model, folder.iter_journal(), 60.0, {"command": ["test"]})
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_final_write_s_memory_does_not_grow_with_the_frame_count(tmp_path):
    model = _model()
    _journal(tmp_path / "short", 2 * FINISH_CHUNK, model)
    _journal(tmp_path / "long", 20 * FINISH_CHUNK, model)
    short, long = _finish_peak_bytes(tmp_path / "short", model), _finish_peak_bytes(tmp_path / "long", model)
    # 18 chunks more: the index's 16 bytes a frame (the names' numbers and their sorted copy),
    # nothing else that grows (held in memory, the poses, markers and lines were 10 kB a frame).
    assert long - short < 64 * 1024, (short, long)
    assert (tmp_path / "long" / "poses.csv").read_text().count("\n") == 20 * FINISH_CHUNK + 1


def test_an_interrupted_final_write_leaves_no_half_file_and_keeps_the_earlier_result(tmp_path):
    model = _model()
    n_frames = 3 * FINISH_CHUNK
    _journal(tmp_path / "r", n_frames, model)
    folder = ResultFolder(tmp_path / "r", resume=True)
    folder.finish(model, folder.iter_journal(), 60.0, {"command": ["first"]})
    before = {name: (tmp_path / "r" / name).read_bytes() for name in ("joints.trc", "poses.csv", "run.json")}
    # A record the pass reaches only after whole chunks have been written breaks it mid-file.
    broken = tmp_path / "r" / "journal" / f"frame_{FIRST + 2 * FINISH_CHUNK + 3:06d}.json"
    broken.write_text('{"frame": ', encoding="utf-8")
    with pytest.raises(ResultError, match="not a frame record"):
        ResultFolder(tmp_path / "r", resume=True).finish(model, None, 60.0, {"command": ["second"]})
    for name, content in before.items():
        assert (tmp_path / "r" / name).read_bytes() == content
    assert sorted(p.name for p in (tmp_path / "r").iterdir() if p.name.startswith(".")) == []
    assert len(journal_frames(tmp_path / "r" / "journal")) == n_frames  # the journal is intact
    # A new result that breaks the same way leaves no final file at all.
    _journal(tmp_path / "new", n_frames, model)
    (tmp_path / "new" / "journal" / broken.name).write_text("[]", encoding="utf-8")
    with pytest.raises(ResultError, match="not a frame record"):
        ResultFolder(tmp_path / "new", resume=True).finish(model, None, 60.0, {"command": ["new"]})
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["journal"]


def test_a_trc_writer_given_fewer_rows_than_its_header_leaves_no_file(tmp_path):
    target = tmp_path / "short.trc"
    with pytest.raises(ValueError, match="2 rows written, the header says 3"):
        with TrcWriter(target, ["A"], 3, 60.0, 0) as writer:
            writer.write([0, 1], np.zeros((2, 1, 3)))
    assert list(tmp_path.iterdir()) == []


def test_the_journal_index_refuses_odd_names_and_records_of_other_frames(tmp_path):
    model = _model()
    _journal(tmp_path / "r", 3, model)
    journal = tmp_path / "r" / "journal"
    assert journal_frames(journal).tolist() == [FIRST, FIRST + 1, FIRST + 2]
    (journal / f"frame_{FIRST + 1:06d}.json").rename(journal / f"frame_{FIRST + 5:06d}.json")
    with pytest.raises(ResultError, match=f"holds frame {FIRST + 1}, not {FIRST + 5}"):
        list(ResultFolder(tmp_path / "r", resume=True).iter_journal())
    (journal / "frame_12.json").write_text("{}", encoding="utf-8")
    with pytest.raises(ResultError, match="frame_12.json: not a frame record's name"):
        journal_frames(journal)


@pytest.mark.parametrize("fmt", ["bvh", "trc", "csv"])
def test_a_streamed_export_is_the_in_memory_export_s_bytes(tmp_path, fmt):
    from hmcpso_dist.results.export import EXPORT_CHUNK, export_folder, export_result, load_result

    model = _model()
    _journal(tmp_path / "r", 2 * EXPORT_CHUNK + 17, model)
    ResultFolder(tmp_path / "r", resume=True).finish(model, None, 60.0, {"command": ["test"]})
    (tmp_path / "whole").mkdir()
    (tmp_path / "streamed").mkdir()
    whole = export_result(load_result(tmp_path / "r"), fmt, tmp_path / "whole" / f"m.{fmt}", "joints", "pose2sim-0.8")
    streamed, n_frames = export_folder(tmp_path / "r", fmt, tmp_path / "streamed" / f"m.{fmt}", "joints",
                                       "pose2sim-0.8")
    assert n_frames == 2 * EXPORT_CHUNK + 17
    assert streamed.read_bytes() == whole.read_bytes()
    # Without joints.trc the rate comes from poses.csv's times, in both.
    (tmp_path / "r" / "joints.trc").unlink()
    (tmp_path / "again").mkdir()
    again, _ = export_folder(tmp_path / "r", fmt, tmp_path / "again" / f"m.{fmt}", "joints", "pose2sim-0.8")
    assert again.read_bytes() == whole.read_bytes()


def test_journaling_and_reading_a_frame_intern_no_name(tmp_path, monkeypatch):
    # pathlib interns every part of a path; a record's name, new every frame and freed again,
    # would use up the interpreter's interned-string table until it grows in a step in a long
    # run (0.9 MB; docs/benchmarks.md, "hmcpso bench soak"). So the journal makes no Path a frame.
    model = _model()
    folder = ResultFolder(tmp_path / "r")
    interned = []
    real_intern = sys.intern
    monkeypatch.setattr(sys, "intern", lambda text: interned.append(text) or real_intern(text))
    for k in range(3):
        folder.record(FrameRecord(frame=FIRST + k, pose=[0.0] * model.n_dof, cost=0.1, evaluations=10))
    records = list(folder.iter_journal())
    monkeypatch.undo()
    assert [r.frame for r in records] == [FIRST, FIRST + 1, FIRST + 2]
    assert not [name for name in interned if name.startswith("frame_")], interned
