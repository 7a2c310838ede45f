"""``python -m sb3_photonic_snn.chip_server``: see :mod:`sb3_photonic_snn.cli.chip_server`."""

from sb3_photonic_snn.cli.chip_server import main

if __name__ == "__main__":
    raise SystemExit(main())
