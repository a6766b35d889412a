"""One-way dependencies: `real_eval` -> `tasks` -> `crl`. `crl` imports neither (environments meet it through
`task.module`), and `tasks` never imports `real_eval`."""

import subprocess
import sys


def test_importing_crl_pulls_in_no_task_code():
    code = ("import sys, crl.train, crl.module, crl.evaluate, crl.policy, crl.data.datamodule, crl.callbacks; "
            "bad = [m for m in ('tasks', 'mujoco', 'real_eval') if m in sys.modules]; print(bad); "
            "sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_no_crl_module_imports_tasks_statically():
    from pathlib import Path

    import crl

    for path in Path(crl.__file__).parent.rglob("*.py"):
        text = path.read_text()
        assert "import tasks" not in text and "from tasks" not in text, path
        assert "real_eval" not in text.replace("`real_eval/`", ""), path


def test_tasks_never_import_real_eval():
    from pathlib import Path

    import tasks

    for path in Path(tasks.__file__).parent.rglob("*.py"):
        text = path.read_text()
        assert "import real_eval" not in text and "from real_eval" not in text, path


def test_every_package_directory_is_installed():
    """pyproject lists the packages by hand (conf/ is installed as crl.conf), so a new subpackage must be added
    there: a missing one works in an editable install and fails in a real one (`tox`, `pip install .`)."""
    from pathlib import Path

    import tomllib

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {str(p.parent.relative_to(root)).replace("/", ".") for top in ("crl", "tasks", "real_eval")
             for p in (root / top).rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)


def test_every_tool_has_a_console_script_whose_target_is_its_main():
    import importlib
    from pathlib import Path

    import tomllib

    root = Path(__file__).resolve().parents[1]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    targets = set()
    for name, target in scripts.items():
        module, function = target.split(":")
        assert callable(getattr(importlib.import_module(module), function)), name
        targets.add(module)
    tools = {"crl.train", "crl.evaluate", "crl.export", "crl.bench", "tasks.collect", "tasks.oracle", "tasks.report",
             "crl.data.importers.ogbench", "crl.data.importers.minari", "crl.data.importers.lerobot", "crl.data.verify",
             "real_eval.synth", "real_eval.convert", "real_eval.offline", "real_eval.replay", "real_eval.run"}
    assert tools <= targets, sorted(tools - targets)
