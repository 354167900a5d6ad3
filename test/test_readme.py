"""The README's two set-up commands are the ones CI runs and the ones users copy."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.+?)\n```", text, flags=re.S)


def test_ci_runs_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    commands = _readme_commands()
    assert ci in commands, f"the last line of .ci/run is not a README command: {ci!r}"
    assert "pytest" in ci


def test_readme_main_command_installs_torch_first():
    main = _readme_commands()[0]
    assert main.index("torch==2.13.0") < main.index("pip install -q -e ")
    assert "empose " in main
