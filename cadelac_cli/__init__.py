"""The ``cadelac`` command line: one module per command, composed in :mod:`cadelac_cli.main`."""
