"""``python -m sb3_photonic_snn.hub``: see :mod:`sb3_photonic_snn.cli.hub`."""

from sb3_photonic_snn.cli.hub import main

if __name__ == "__main__":
    raise SystemExit(main())
