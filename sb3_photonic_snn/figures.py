"""``python -m sb3_photonic_snn.figures``: see :mod:`sb3_photonic_snn.cli.figures`."""

from sb3_photonic_snn.cli.figures import main

if __name__ == "__main__":
    raise SystemExit(main())
