"""poricov.deploy — the files a deployment needs, shipped with the package: Zenoh configs
(zenoh/*.json5), scenarios (scenarios/*.toml), the certificate script (certs.sh), examples.

Located with importlib.resources, so they are found the same from a checkout, an editable
install or a wheel."""

from importlib.resources import files
from pathlib import Path


def deploy_file(*parts: str) -> Path:
    """The path of a shipped deployment file, e.g. deploy_file("zenoh", "peer.json5")."""
    path = files(__name__).joinpath(*parts)
    if not isinstance(path, Path):  # a zip import: the files are not on disk
        raise RuntimeError(f"poricov.deploy is not installed as files on disk ({path}); "
                           "install the poricov wheel with pip instead of importing it from a zip.")
    if not path.exists():
        raise FileNotFoundError(f"{path}: not shipped with this poricov install; reinstall the package.")
    return path
