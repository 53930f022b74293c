"""armsight's command line (a typer app): thin wrappers over labeler and estimator."""
