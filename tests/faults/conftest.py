from tests.integration.conftest import hosts, hub

__all__ = ["hosts", "hub"]
