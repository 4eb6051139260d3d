"""The offline record tools (report, export, reading an MCAP) load neither Zenoh nor Textual;
the recorder and the replay load Zenoh but never Textual (only the CLI's dash does)."""

from __future__ import annotations

import pytest

from tests.test_layering import loaded_after_import


@pytest.mark.parametrize(
    "module",
    ["coordinator.commands.report", "coordinator.commands.export", "coordinator.record.report",
     "coordinator.record.export", "coordinator.record.mcapfile", "coordinator.link.tlog"],
)  # fmt: skip
def test_offline_record_tools_load_no_zenoh_nor_textual(module: str) -> None:
    loaded = loaded_after_import(module)
    assert not loaded & {"zenoh", "textual"}, sorted(loaded & {"zenoh", "textual"})


@pytest.mark.parametrize("module", ["coordinator.record.recorder", "coordinator.record.replay"])
def test_the_recorder_and_the_replay_never_load_textual(module: str) -> None:
    assert "textual" not in loaded_after_import(module)
