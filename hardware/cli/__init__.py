"""`wolf` subcommands owned by the hardware package."""
