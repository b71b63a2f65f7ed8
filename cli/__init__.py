"""Command-line adapter: ``undertone <command>``. Only this package prints."""
