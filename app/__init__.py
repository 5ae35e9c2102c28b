"""LWA4 obstacle-avoidance application: CLI, interactive viser server, experiments, benchmark."""
