"""The `skytrack` command: composes sim, service and agent into processes."""
