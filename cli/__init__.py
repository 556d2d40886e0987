"""The `mbrl` command line: thin Typer wrappers around mbrl_tools."""
