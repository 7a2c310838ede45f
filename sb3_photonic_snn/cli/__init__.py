"""The command-line front-end: ``train``, ``evaluate``, ``calibrate``, ``figures``, ``enjoy``, ``sweep``
and ``chip_server`` (each also runs as ``python -m sb3_photonic_snn.NAME`` and as the console script
``sb3-photonic-NAME``), with the yaml reader (``config.py``), the report plots (``plots.py``) and what
they share (``common.py``)."""
