"""``python -m sb3_photonic_snn.train``: see :mod:`sb3_photonic_snn.cli.train`."""

from sb3_photonic_snn.cli.train import main

if __name__ == "__main__":
    raise SystemExit(main())
