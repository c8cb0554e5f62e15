"""The README's Python examples run as written (in order, one namespace), and its two commands
are where .ci/run and users look for them."""
import pathlib
import re

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run():
    text = README.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, str(README), "exec"), namespace)  # noqa: S102 - our own README
    assert namespace["infos"]["body_0"]["synchronized"]  # the passivity example synchronizes


def test_readme_has_both_commands_after_their_markers():
    lines = README.read_text().splitlines()
    for marker, needle in (("<!-- main-command -->", "python -m baselines.evaluate"),
                           ("<!-- test-command -->", "python -m pytest")):
        i = lines.index(marker)
        assert lines[i + 1] == "```bash" and needle in lines[i + 2]
