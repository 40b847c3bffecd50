"""Import a repository script that is not a package module (benchmarks/*.py, tests/suite_summary.py)."""
import importlib.util
import os

REPO = os.path.join(os.path.dirname(__file__), "..", "..")


def load_script(relative_path: str):
    """The module of the script at ``relative_path`` from the repository root, freshly executed."""
    path = os.path.join(REPO, relative_path)
    name = os.path.splitext(os.path.basename(path))[0]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
