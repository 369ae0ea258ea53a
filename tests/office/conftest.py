import pytest

from renderer.scenes.office import build_office_module


@pytest.fixture(scope="session")
def module():
    return build_office_module()
