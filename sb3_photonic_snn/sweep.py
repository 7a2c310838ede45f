"""``python -m sb3_photonic_snn.sweep``: see :mod:`sb3_photonic_snn.cli.sweep`."""

from sb3_photonic_snn.cli.sweep import main

if __name__ == "__main__":
    raise SystemExit(main())
