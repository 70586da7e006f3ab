"""Command-line entry points (click). Errors become one line and an exit code here only."""
