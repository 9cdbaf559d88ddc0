"""``ilp scenario ...``: scenario files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilp.cli.options import print_rich

__all__ = ["scenario_app", "scenario_check"]

scenario_app = typer.Typer(help="Scenario files.", no_args_is_help=True)


@scenario_app.command("check")
def scenario_check(
    scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override: key=value.")] = None,
) -> None:
    """Validate a scenario file and print it with every default filled in."""
    import yaml

    from ilp.scenario import load_scenario

    sc = load_scenario(scenario, list(set_ or []))
    print_rich(yaml.safe_dump(sc.model_dump(mode="json"), sort_keys=False), end="")
