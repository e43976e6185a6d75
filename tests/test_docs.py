"""The offline docs (`epipolar-sfm docs`): every notebook renders, every page links every other page,
the maths is in math elements (and KaTeX accepts it), no Quarto syntax or prompts leak into the text,
every figure a notebook holds is on its page, and nothing is fetched from the network.

The site is built once per test session (about 10 s); the checks read it with `html.parser`."""
import functools
import json
import posixpath
import re
import shutil
import subprocess
import warnings
from html.parser import HTMLParser
from pathlib import Path

import pytest

pytest.importorskip("nbconvert")

from epipolar_sfm.core import repo_root  # noqa: E402

ROOT = repo_root()
NBS = ROOT / "nbs"
KATEX = ROOT / "epipolar_sfm" / "assets" / "katex" / "katex.min.js"


def notebooks():
    "Every notebook of nbs/ (sub-folders too), as nbdev and `build_docs` see them."
    return sorted(p for p in NBS.rglob("*.ipynb") if not any(q.startswith((".", "_")) for q in p.relative_to(NBS).parts))


def page_of(nb: Path) -> str:
    return nb.relative_to(NBS).with_suffix(".html").as_posix()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from epipolar_sfm.studies.docs import build_docs
    out = tmp_path_factory.mktemp("docs")
    error = None
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            build_docs(ROOT, out)
        except RuntimeError as e:          # a notebook that did not render: its page says why, the others exist
            error = str(e)
    return out, error, w


class Page(HTMLParser):
    "Text outside math/code/script elements, the navigation links, every link and image, the `.math` elements."
    skip = {"script", "style", "code", "pre", "math", "svg", "textarea"}
    void = {"br", "img", "hr", "meta", "link", "input", "wbr", "col", "area", "base", "source", "track", "embed"}

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.text, self.nav, self.links, self.imgs, self.maths = [], [], [], [], [], []
        self.head_refs, self.h1 = [], None
        self._math, self._h1 = None, None

    def _hidden(self):
        return any(t in self.skip or "math" in c.split() or any(k.startswith("katex") for k in c.split())
                   for t, c in self.stack)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = a.get("class") or ""
        if tag == "a" and a.get("href"):
            (self.nav if any(t == "nav" for t, _ in self.stack) else self.links).append((a["href"], []))
        if tag == "img": self.imgs.append(a.get("src", ""))
        if tag in ("link", "script") and (a.get("href") or a.get("src")): self.head_refs.append(a.get("href") or a.get("src"))
        if tag == "h1" and self.h1 is None: self._h1 = []
        if "math" in cls.split() and self._math is None: self._math = (len(self.stack), "display" in cls.split(), [])
        if tag not in self.void: self.stack.append((tag, cls))

    def handle_endtag(self, tag):
        if tag in self.void or not any(t == tag for t, _ in self.stack): return
        while self.stack:
            t, _ = self.stack.pop()
            if self._math is not None and len(self.stack) == self._math[0]:
                self.maths.append(("".join(self._math[2]), self._math[1])); self._math = None
            if tag == "h1" and self._h1 is not None and t == "h1":
                self.h1 = "".join(self._h1).rstrip("#").strip(); self._h1 = None
            if t == tag: break

    def handle_data(self, data):
        if self._math is not None: self._math[2].append(data)
        if self._h1 is not None and not any(c == "anchor-link" for _, c in self.stack): self._h1.append(data)
        for t, _ in reversed(self.stack):
            if t == "a" and any(x == "nav" for x, _ in self.stack) and self.nav: self.nav[-1][1].append(data); break
        if not self._hidden(): self.text.append(data)


@functools.lru_cache(maxsize=None)
def parse(path: Path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


def test_every_notebook_renders(site):
    out, error, w = site
    assert error is None, error
    nbs = notebooks()
    missing = [page_of(nb) for nb in nbs if not (out / page_of(nb)).exists()]
    assert not missing, f"pages not written: {missing}"
    # nbdev runs cells that mix imports with other code while rendering: keep imports in cells of their own
    mixed = [" | ".join(str(x.message).split("---")[1].strip().splitlines()[:2]) for x in w
             if "imports and other code" in str(x.message)]
    assert not mixed, f"cells that mix imports and code (nbdev runs them while rendering): {mixed}"
    html = (out / "03_geometry.html").read_text()
    assert "inverse_warp" in html and "Inverse warping" in html


def test_navigation_links_every_page_in_order(site):
    out, _, _ = site
    nbs = notebooks()
    pages = [page_of(nb) for nb in nbs]
    top = sorted(p for p in pages if "/" not in p and p != "index.html")
    sub = sorted((p for p in pages if "/" in p), key=lambda p: (posixpath.dirname(p), p))
    order = (["index.html"] if "index.html" in pages else []) + top + sub
    titles = {p: parse(out / p).h1 for p in pages}
    for page in pages:
        doc = parse(out / page)
        here = posixpath.dirname(page)
        targets = [posixpath.normpath(posixpath.join(here, h)) for h, _ in doc.nav]
        assert targets == order, f"{page}: navigation {targets} != {order}"
        texts = ["".join(t).strip() for _, t in doc.nav]
        assert texts == [titles[p] for p in order], f"{page}: link texts {texts} are not the pages' titles"
        for href, _ in doc.links:                              # every local link leads to a page or file that exists
            if re.match(r"^(https?:|mailto:|data:|#)", href): continue
            target = posixpath.normpath(posixpath.join(here, href.split("#")[0]))
            assert (out / target).exists(), f"{page}: broken link {href}"


def test_sidebar_sections_follow_the_notebook_numbers(site):
    "Library: the notebooks numbered below 40; Studies: from 40 on; a sub-folder's pages under the folder's name."
    out, _, _ = site
    html = (out / "index.html").read_text(encoding="utf-8")
    nav = html[html.index('<nav class="sidebar"'):html.index("</nav>")]
    section, seen = "", []
    for label, href in re.findall(r'<li class="nav-section">([^<]*)</li>|<li><a href="([^"]+)"', nav):
        if label:
            section = label; seen.append(label); continue
        num = re.match(r"\d+", posixpath.basename(href))
        want = posixpath.dirname(href) or ("" if num is None else "Library" if int(num.group()) < 40 else "Studies")
        assert section == want, f"{href}: in the section {section!r}, expected {want!r}"
    assert seen[:2] == ["Library", "Studies"] and len(seen) == len(set(seen)), seen


def test_no_raw_tex_quarto_syntax_or_prompts(site):
    out, _, _ = site
    for nb in notebooks():
        doc = parse(out / page_of(nb))
        text = "".join(doc.text)
        where = page_of(nb)
        assert "$$" not in text, f"{where}: untypeset display maths: ...{text[text.find('$$') - 60:text.find('$$') + 60]}..."
        m = re.search(r"\\(frac|hat|tilde|mathbf|sum|begin|left|operatorname)\b", text)
        assert m is None, f"{where}: TeX command in the text: ...{text[max(m.start() - 60, 0):m.end() + 60]}..."
        m = re.search(r"\$[^$\n]{1,300}?\$", text)
        assert m is None, f"{where}: untypeset inline maths: {m.group(0)!r}"
        for bad in ("{target=", "{style=", "{.callout", "::: {", "In\xa0[", "In [ ]", "Out[", "{=html}"):
            assert bad not in text, f"{where}: {bad!r} in the page text"


def test_every_figure_is_shown(site):
    "Each PNG a notebook holds in a cell the docs show is on its page (same pixels, counted)."
    out, _, _ = site
    hidden = re.compile(r"^\s*#\|\s*(hide|exports?|exporti|include:\s*false|output:\s*false)\b", re.M)
    for nb in notebooks():
        cells = json.loads(nb.read_text(encoding="utf-8"))["cells"]
        pngs = [o["data"]["image/png"] for c in cells if c["cell_type"] == "code"
                and not hidden.search("".join(c["source"])) for o in c.get("outputs", [])
                if "image/png" in o.get("data", {})]
        pngs = ["".join(p) if isinstance(p, list) else p for p in pngs]
        doc = parse(out / page_of(nb))
        shown = [s.split(",", 1)[1] for s in doc.imgs if s.startswith("data:image/png;base64,")]
        assert len(shown) >= len(pngs), f"{page_of(nb)}: {len(pngs)} figures in the notebook, {len(shown)} on the page"
        for p in pngs:
            assert p.replace("\n", "") in shown, f"{page_of(nb)}: a figure of the notebook is not on the page"


def test_offline_no_cdn(site):
    "Stylesheets, scripts and fonts are local files of the site: nothing is fetched at view time."
    out, _, _ = site
    for nb in notebooks():
        page = page_of(nb)
        doc = parse(out / page)
        assert doc.head_refs, page
        for ref in doc.head_refs:
            assert not re.match(r"^(https?:)?//", ref), f"{page}: {ref} is fetched from the network"
            assert (out / posixpath.normpath(posixpath.join(posixpath.dirname(page), ref))).exists(), f"{page}: {ref} missing"
        assert not re.search(r"""(src|href)=["'](https?:)?//[^"']*\.(js|css|woff2?)\b""", (out / page).read_text())
    css = (out / "katex" / "katex.min.css").read_text()
    fonts = re.findall(r"url\(([^)]+)\)", css)
    assert fonts and all((out / "katex" / f).exists() for f in fonts)


def test_math_elements_are_valid_katex(site):
    "Every formula the pages hold is accepted by the KaTeX they ship (run under node, where it exists)."
    node = shutil.which("node")
    if node is None: pytest.skip("node is not installed: cannot run KaTeX outside a browser")
    out, _, _ = site
    maths = [(tex, disp, page_of(nb)) for nb in notebooks() for tex, disp in parse(out / page_of(nb)).maths]
    assert len(maths) > 100                      # the notebooks are full of equations
    script = """
const katex = require(process.argv[1]);
const items = JSON.parse(require("fs").readFileSync(0, "utf8"));
const bad = [];
for (const [tex, display, page] of items) {
  try { katex.renderToString(tex, {displayMode: display, throwOnError: true}); }
  catch (e) { bad.push([page, tex, String(e.message).slice(0, 200)]); }
}
process.stdout.write(JSON.stringify(bad));
"""
    r = subprocess.run([node, "-e", script, str(KATEX)], input=json.dumps(maths), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    bad = json.loads(r.stdout)
    assert not bad, f"{len(bad)} formulas KaTeX rejects, e.g. {bad[:3]}"


def test_quarto_config_is_consistent(capsys):
    "The Quarto path: _quarto.yml with nbdev.yml, sidebar.yml and styles.css; nbdev writes nbdev.yml and sidebar.yml as committed/needed."
    import yaml
    from nbdev.config import get_config
    from nbdev.quarto import _nbdev_yml, nbdev_sidebar
    cfg = get_config(path=ROOT)
    q = yaml.safe_load((NBS / "_quarto.yml").read_text())
    assert q["project"]["type"] == "website" and set(q["metadata-files"]) == {"nbdev.yml", "sidebar.yml"}
    assert q["format"]["html"]["css"] == "styles.css" and (NBS / "styles.css").exists()
    vals = {k: cfg[k] for k in ["title", "description", "branch", "git_url", "doc_host", "doc_baseurl"]}
    assert (NBS / "nbdev.yml").read_text() == _nbdev_yml.format(doc_path=cfg.doc_path.name, **vals)
    if not cfg.custom_sidebar or not (NBS / "sidebar.yml").exists():
        nbdev_sidebar.__wrapped__(path=NBS, printit=True, force=True)   # what nbdev_docs will write
        side = yaml.safe_load(capsys.readouterr().out)
    else:
        side = yaml.safe_load((NBS / "sidebar.yml").read_text())
    listed = json.dumps(side)
    for nb in notebooks():
        assert nb.name in listed, f"sidebar.yml would not list {nb.name}"


def test_pages_typeset_in_chromium(site, tmp_path):
    "Where a Chromium exists: load three pages headless and check KaTeX replaced every formula (no errors)."
    exe = next((shutil.which(x) for x in ("chromium", "chromium-browser", "google-chrome") if shutil.which(x)), None)
    if exe is None: pytest.skip("no Chromium: the in-browser check is done where one is installed")
    out, _, _ = site
    for page in ("03_geometry.html", "04_epipolar.html", "17_losses.html"):
        n_math = len(parse(out / page).maths)
        r = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-quic",
                            "--disable-background-networking", "--disable-component-update", "--disable-sync",
                            f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000", "--dump-dom",
                            (out / page).as_uri()], capture_output=True, text=True, timeout=60)
        dom = r.stdout
        assert n_math > 10 and dom.count('class="katex"') >= n_math, page
        assert "katex-error" not in dom, f"{page}: KaTeX could not typeset a formula"


def test_links_go_to_pages_or_files_that_exist(site):
    "No link to settings.ini's placeholder hosts (the doc site, the GitHub repository): pages, source files, anchors."
    import configparser
    out, _, _ = site
    ini = configparser.ConfigParser(); ini.read(ROOT / "settings.ini")
    invented = [ini["DEFAULT"][k].rstrip("/") for k in ("doc_host", "git_url")]
    bad = []
    for nb in notebooks():
        page = page_of(nb)
        for href, _ in parse(out / page).links + parse(out / page).nav:
            if any(href.startswith(h) for h in invented): bad.append(f"{page}: {href}")
            elif not re.match(r"^([a-z]+:|#)", href):
                target = Path(posixpath.normpath(posixpath.join(str(out), posixpath.dirname(page), href.split("#")[0])))
                if not target.exists(): bad.append(f"{page}: {href} (no such file)")
    assert not bad, bad[:10]
    source = [h for nb in notebooks() for h, _ in parse(out / page_of(nb)).links if h.endswith(".py")]
    assert any(h.endswith("epipolar_sfm/trainer.py") for h in source), source[:5]   # "source" opens the checkout's file
