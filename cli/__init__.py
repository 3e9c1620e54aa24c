"""The ``gneva`` command line (package ``gneva_cli``): click commands over the library."""
