"""Fixtures of the multi-process tests."""

import pytest

from tests.support.rawmav import KEY


@pytest.fixture
def key_file(tmp_path):
    """A MAVLink signing key file holding ``KEY`` as hex, for uav-sim's ``--signing-key``."""
    path = tmp_path / "key"
    path.write_text(KEY.hex())
    return path
