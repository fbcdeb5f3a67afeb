"""The `wolf` command line: one entry point, subcommands registered lazily by module path."""
