"""Test-wide settings: ray plans are cached, and the checkpoint key kept, in folders of the test
session, never the user's."""

import pytest

from torchstereo.render.plan_cache import ENVIRONMENT


@pytest.fixture(autouse=True, scope="session")
def _plan_cache_of_the_session(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(ENVIRONMENT, str(tmp_path_factory.mktemp("plan_cache")))
        patch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield
