"""A person's override is journaled with its prefix once ("held by a person", never twice)."""

from __future__ import annotations

import pytest

from gatekeeper.daemon import control
from gatekeeper.daemon.queue import Queue


@pytest.mark.parametrize(("reason", "expected"), [
    (None, "held by a person"),
    ("", "held by a person"),
    ("held by a person", "held by a person"),
    ("Held by a person: nozzle  worn", "held by a person: nozzle worn"),
    ("by a person", "held by a person"),
    ("by a personal request", "held by a person: by a personal request"),
    ("the bed\nis wet", "held by a person: the bed is wet"),
])
def test_the_prefix_appears_once(reason, expected):
    assert control.by_a_person("held", reason) == expected


def test_journaled_reasons_of_default_overrides_do_not_repeat(tmp_path):
    queue = Queue(tmp_path)
    model = queue.incoming / "part.stl"
    model.write_text("solid a\nendsolid a\n")
    job, _ = queue.submit([("model", model)], name="part")
    held = control.hold_job(queue, job.id)
    assert held.transitions[-1].reason == "held by a person" and held.reasons == ["held by a person"]
    cancelled = control.cancel_job(queue, job.id)
    assert cancelled.transitions[-1].reason == "cancelled by a person"
    assert cancelled.reasons == ["cancelled by a person"]
    retried = control.retry_job(queue, job.id, "retried by a person: new filament")
    assert retried.transitions[-1].reason == "retried by a person: new filament"
    removed = control.remove_job(queue, control.cancel_job(queue, job.id, "by a person").id)
    assert [t.reason for t in removed.transitions[-2:]] == ["cancelled by a person", "removed by a person"]
