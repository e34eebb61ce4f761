import pytest

from flight.airframe import get_airframe


@pytest.fixture(scope="session")
def naca():
    return get_airframe("xwing-naca0015")


@pytest.fixture(scope="session")
def ag25():
    return get_airframe("xwing-ag25")


@pytest.fixture(scope="session")
def quad():
    return get_airframe("quad")
