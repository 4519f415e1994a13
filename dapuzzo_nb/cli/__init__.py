"""Command-line interface: ``dapuzzo`` (see :mod:`dapuzzo_nb.cli.main`)."""
