"""What the commands print: gymnasium's v4 deprecation once per env, not at every env they make."""

import warnings

import gymnasium as gym

from sb3_photonic_snn.cli.common import quiet_repeats


def test_the_v4_deprecation_is_said_once_per_env():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        quiet_repeats()  # what every command does first (run_cli)
        for _ in range(3):
            gym.make("Walker2d-v4").close()
            gym.make("Hopper-v4").close()
    said = [str(w.message) for w in caught if "is out of date" in str(w.message)]
    assert len(said) == 2 and any("Walker2d-v4" in m for m in said) and any("Hopper-v4" in m for m in said)
