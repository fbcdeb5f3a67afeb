"""`wolf` subcommands owned by the simulator harness."""
