"""The README's Python examples each run on their own (a fresh namespace, as pasted into a new
interpreter) and print their result, and its two commands are where .ci/run and users look for
them."""
import contextlib
import io
import pathlib
import re

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_each_readme_example_runs_alone_and_shows_its_result(index):
    namespace: dict = {"__name__": "__main__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(BLOCKS[index], f"{README}:block {index}", "exec"), namespace)  # noqa: S102
    assert out.getvalue().strip(), "the example prints nothing"
    if "passivity" in BLOCKS[index]:
        assert namespace["infos"]["body_0"]["synchronized"]  # the passivity example synchronizes
        assert out.getvalue().split()[0] == "True"


def test_readme_has_both_commands_after_their_markers():
    lines = README.read_text().splitlines()
    for marker, needle in (("<!-- main-command -->", "python -m training.compare"),
                           ("<!-- test-command -->", "python -m pytest")):
        i = lines.index(marker)
        assert lines[i + 1] == "```bash" and needle in lines[i + 2]
