"""One module per CLI sub-command (see :mod:`jaxnav.cli`)."""
