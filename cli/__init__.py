"""The ``bf`` command line (click). Subcommands import heavy dependencies only when they run."""
