"""`wolf` subcommands owned by the world-model package."""
