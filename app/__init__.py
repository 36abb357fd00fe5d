"""featbench service: REST API, browser portal and the command line (composition root)."""
