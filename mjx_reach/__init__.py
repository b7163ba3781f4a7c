"""mjx_reach."""
