from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.integration.harness import Hub
from tests.integration.netns import hosts

__all__ = ["hosts", "hub"]


@pytest.fixture
def hub(tmp_path) -> Iterator[Hub]:
    hub = Hub(tmp_path)
    try:
        yield hub
    finally:
        hub.close()
