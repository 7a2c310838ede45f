"""``python -m sb3_photonic_snn.evaluate``: see :mod:`sb3_photonic_snn.cli.evaluate`."""

from sb3_photonic_snn.cli.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
