"""The side channel of training progress on the pool (``rl.step_files``): what a worker
writes after each update, what the parent reads, and that it adds up to the trainings' total."""

from __future__ import annotations

from pathlib import Path

from rarrl_des.rl.step_files import StepFiles, report_step


def test_step_files_report_what_is_new_capped_and_finished_to_the_total():
    with StepFiles([6144, 4096]) as files:
        folder = files.dir
        assert files.poll() == 0  # nothing started
        report_step(files.path(0), 2048)
        assert files.poll() == 2048
        assert files.poll() == 0  # only what is new
        report_step(files.path(0), 4096)
        report_step(files.path(1), 2048)
        assert files.poll() == 2048 + 2048
        Path(files.path(1)).write_text("")  # being rewritten: skipped, read next time
        Path(files.path(0)).write_text("40")  # caught half-written (a prefix of "4096\n")
        assert files.poll() == 0 and files.reported == [4096, 2048]  # smaller: ignored
        report_step(files.path(1), 8192)  # more than the training counts for: capped
        assert files.poll() == 2048
        assert files.finish(1) == 0
        assert files.finish(0) == 6144 - 4096  # the rest of it
        assert files.poll() == 0
        assert sum(files.reported) == 6144 + 4096
    assert not folder.exists()  # the folder is removed
