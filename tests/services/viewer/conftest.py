"""The localiser tests' loopback fixtures (router per test, services as clients)."""

from tests.services.localiser.conftest import (  # noqa: F401
    HOTEL,
    endpoint,
    root,
    router,
    services,
    wait_for,
    write_config,
)
