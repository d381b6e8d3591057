"""--ray HOST:PORT that nothing answers is one line within seconds (Ray's client retried 2+ minutes)."""
import pytest

from geoweather.config import ConfigError
from geoweather.distribute.ray_backend import probe_address


@pytest.mark.parametrize("address, needle", [("256.1.1.1:1", "cannot reach the Ray cluster at '256.1.1.1:1'"),
                                              ("127.0.0.1:1", "cannot reach"), ("localhost:99999", "not in 1..65535")])
def test_an_unreachable_ray_address_is_one_line_not_a_wait(address, needle):
    with pytest.raises(ConfigError, match=needle):
        probe_address(address)


def test_auto_and_ray_client_addresses_are_left_to_ray():
    probe_address("auto")
    probe_address("ray://head:10001")
