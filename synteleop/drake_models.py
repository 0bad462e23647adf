"""Where Drake's `package://drake_models/...` files come from.

Drake normally downloads the `drake_models` package on first use. With no
network, point it at a local copy: the config field `drake_models` (a path)
wins, then the environment variable SYNTELEOP_DRAKE_MODELS, else Drake's own
(downloading) default. Every parser in the project is made by `make_parser`.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "SYNTELEOP_DRAKE_MODELS"
PACKAGE = "drake_models"

ALLEGRO_RIGHT_SDF = "package://drake_models/allegro_hand_description/sdf/allegro_hand_description_right.sdf"
IIWA14_URDF = "package://drake_models/iiwa_description/urdf/iiwa14_primitive_collision.urdf"
MUSTARD_SDF = "package://drake_models/ycb/006_mustard_bottle.sdf"


def ycb_sdf(name: str) -> str:
    """The package URL of the YCB model `name` (e.g. "003_cracker_box")."""
    return f"package://drake_models/ycb/{name}.sdf"


class DrakeModelsError(RuntimeError):
    """The configured local drake_models folder is missing or is not that package."""


def resolve_models_dir(configured: str | os.PathLike | None = None) -> Path | None:
    """The local drake_models folder to use, or None for Drake's download.

    `configured` (a config field) overrides the environment variable. A folder
    that does not exist or has no package.xml naming `drake_models` is an error,
    never a silent fall-back to the network.
    """
    value = configured if configured not in (None, "") else os.environ.get(ENV_VAR, "")
    if not value:
        return None
    path = Path(value).expanduser().resolve()
    manifest = path / "package.xml"
    if not manifest.is_file():
        raise DrakeModelsError(
            f"drake_models folder {path} (from {'config' if configured else ENV_VAR}) "
            "has no package.xml; point it at a copy of Drake's drake_models package"
        )
    if f"<name>{PACKAGE}</name>" not in manifest.read_text(errors="replace"):
        raise DrakeModelsError(f"{manifest} does not declare the package '{PACKAGE}'")
    return path


def configure_package_map(package_map, configured: str | os.PathLike | None = None) -> Path | None:
    """Make `package_map` (pydrake PackageMap) resolve drake_models locally when set."""
    path = resolve_models_dir(configured)
    if path is not None:
        if package_map.Contains(PACKAGE):
            package_map.Remove(PACKAGE)
        package_map.Add(PACKAGE, str(path))
    return path


def make_parser(plant, configured: str | os.PathLike | None = None, *, auto_renaming: bool = False):
    """A pydrake Parser for `plant` (MultibodyPlant or RobotDiagramBuilder's plant)."""
    from pydrake.multibody.parsing import Parser

    parser = Parser(plant)
    parser.SetAutoRenaming(auto_renaming)
    configure_package_map(parser.package_map(), configured)
    return parser
