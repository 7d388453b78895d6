"""The six optimisers; use them through :func:`tsvec_core.plan`."""
