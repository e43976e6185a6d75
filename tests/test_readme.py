"The README's commands are the ones CI runs, and they are what the index notebook says."
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_CMD = 'pip install -e ".[dev]" && nbdev_test && pytest'
RUN_CMD = "pip install -e . && epipolar-sfm demo"


def _shell_blocks(text):
    return [b.strip() for b in re.findall(r"```(?:sh|bash)\n(.*?)```", text, re.S)]


def test_readme_states_exactly_two_setup_commands():
    text = (ROOT / "README.md").read_text()
    start = text.index("## Get started")
    section = text[start:text.index("\n## ", start + 1)]
    assert _shell_blocks(section) == [RUN_CMD, TEST_CMD], _shell_blocks(section)
    later = _shell_blocks(text[text.index("\n## ", start + 1):])
    assert later, "the user guide's recipes (KITTI, own frames) follow the setup commands"
    for b in later:                              # they use commands that exist
        from epipolar_sfm.studies.cli import COMMANDS
        for cmd in re.findall(r"epipolar-sfm ([a-z-]+)", b): assert cmd in COMMANDS, cmd


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert TEST_CMD in [line.strip() for line in ci], "CI must run the README's test command verbatim"
    torch_line = next(i for i, l in enumerate(ci) if "torch==2.13.0" in l and "install" in l)
    test_line = next(i for i, l in enumerate(ci) if l.strip() == TEST_CMD)
    assert torch_line < test_line, "CI must install torch==2.13.0 before the package"


def test_torch_requirement_is_a_range():
    ini = (ROOT / "settings.ini").read_text()
    req = re.search(r"^requirements\s*=(.*)$", ini, re.M).group(1).split()
    torch_req = [r for r in req if r.startswith("torch")]
    assert torch_req and ">=" in torch_req[0] and "==" not in torch_req[0], torch_req


# external references the README may cite; the project itself owns no host (settings.ini's doc_host and git_url
# are placeholders that do not exist), so its own pages are linked relatively: the notebooks and files here
EXTERNAL_HOSTS = {"quarto.org", "www.cvlibs.net", "arxiv.org", "doi.org", "github.com/ClementPinard", "github.com/tinghuiz",
                  "github.com/nianticlabs", "pytorch.org", "docs.pytorch.org", "onnxruntime.ai", "onnx.ai", "nbdev.fast.ai"}


def _links(text):
    md = re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)
    html = re.findall(r"""(?:href|src)=["']([^"']+)["']""", text)
    return md + html


def test_readme_links_resolve_and_point_nowhere_invented():
    import configparser
    text = (ROOT / "README.md").read_text()
    ini = configparser.ConfigParser(); ini.read(ROOT / "settings.ini")
    invented = {re.sub(r"^https?://", "", ini["DEFAULT"][k]).split("/")[0] for k in ("doc_host", "git_url")}
    links = _links(text)
    assert links, "the README links its notebooks"
    bad = []
    for link in links:
        if link.startswith("#") or link.startswith("mailto:"): continue
        m = re.match(r"^https?://([^/]+)(/[^/?#]*)?", link)
        if m:
            host, first = m.group(1), (m.group(2) or "").strip("/")
            if host in invented or not ({host, f"{host}/{first}"} & EXTERNAL_HOSTS): bad.append(f"{link}: host not listed")
        elif not (ROOT / link.split("#")[0]).exists():
            bad.append(f"{link}: no such file in the repository")
    assert not bad, bad


def test_python_section_imports_from_the_front_door():
    "The README's Python section imports from `epipolar_sfm` itself, and every name it imports is there."
    import importlib
    text = (ROOT / "README.md").read_text()
    start = text.index("## Python and export")
    section = text[start:text.index("\n## ", start + 1)]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    imports = [l for b in blocks for l in b.splitlines() if l.startswith(("from ", "import "))]
    assert imports and all(l.startswith("from epipolar_sfm import ") for l in imports), imports
    pkg = importlib.import_module("epipolar_sfm")
    for line in imports:
        for name in line[len("from epipolar_sfm import "):].split(","):
            name = name.strip()
            assert name in pkg.__all__ and getattr(pkg, name) is not None, name


def test_what_is_where_lists_every_notebook_once():
    "The README's layout table names each numbered notebook once, in the order of their numbers (the order data flows)."
    text = (ROOT / "README.md").read_text()
    start = text.index("## What is where")
    section = text[start:text.index("\n## ", start + 1)]
    listed = re.findall(r"\[`(\d\d_\w+)`\]\(nbs/\1\.ipynb\)", section)
    on_disk = sorted(p.stem for p in (ROOT / "nbs").glob("[0-9][0-9]_*.ipynb"))
    assert listed == on_disk, (sorted(set(on_disk) - set(listed)), sorted(set(listed) - set(on_disk)))
