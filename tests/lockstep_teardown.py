"""Test teardown for lockstep networks: import `close_lockstep_networks` into a test module
(autouse) and every LockstepNetwork its tests build - directly or through LockstepPlant -
is closed when the test ends (LockstepNetwork.close shuts its nodes down), so no LockstepBus
is left for the garbage collector to report as "not properly shut down"."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from dbc.lockstep import LockstepNetwork


@pytest.fixture(autouse=True)
def close_lockstep_networks(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    made: list[LockstepNetwork] = []
    init = LockstepNetwork.__init__

    def tracking_init(self: LockstepNetwork, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(LockstepNetwork, "__init__", tracking_init)
    yield
    for net in made:
        net.close()
