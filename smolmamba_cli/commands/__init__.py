"""One module per command group: typer command functions at module level (smolmamba_cli.cli registers
them), each a thin layer over library functions, importing heavy libraries lazily."""
