"""``python -m sb3_photonic_snn.enjoy``: see :mod:`sb3_photonic_snn.cli.enjoy`."""

from sb3_photonic_snn.cli.enjoy import main

if __name__ == "__main__":
    raise SystemExit(main())
