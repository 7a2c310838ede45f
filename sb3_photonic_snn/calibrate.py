"""``python -m sb3_photonic_snn.calibrate``: see :mod:`sb3_photonic_snn.cli.calibrate`."""

from sb3_photonic_snn.cli.calibrate import main

if __name__ == "__main__":
    raise SystemExit(main())
