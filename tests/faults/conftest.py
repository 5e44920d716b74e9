from tests.integration.conftest import hub

__all__ = ["hub"]
