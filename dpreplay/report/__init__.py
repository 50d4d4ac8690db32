"""Reports and figures (matplotlib lives here, never in the math modules)."""
