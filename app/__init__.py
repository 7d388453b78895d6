"""tsvec app: viser planning studio, robot replay and the ``tsvec`` command line."""
