"""The web editor in a real browser: web/tests/*.test.mjs (playwright-core driving
Debian's chromium) against a real ``betweener serve`` with the bundled model.

`make test` installs chromium and builds the editor first; the browser tests
write their measured figures (drag frame rate, constraint distance) to a JSON
report printed here, and screenshots to $BETWEENER_SCREENSHOTS when it is set
(docs/ holds the committed ones).
"""

import json
import os
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from servers import running_server, start_server, wait_for

ROOT = Path(__file__).resolve().parents[1]
WEB = ROOT / "web"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")


def _browser_ready() -> None:
    missing = [what for what, ok in [
        ("Debian's chromium (apt-get install chromium)", Path(CHROMIUM).exists()),
        ("node and npm", shutil.which("node") is not None),
        ("web/node_modules (npm ci in web/)", (WEB / "node_modules").is_dir()),
        ("the editor's build (npm run build in web/)", (ROOT / "src/betweener/static/index.html").exists()),
    ] if not ok]
    if missing:
        pytest.fail("the browser tests need " + ", ".join(missing) + ": `make test` installs them")


@pytest.fixture
def editor_server(tmp_path):
    _browser_ready()
    with running_server(tmp_path) as server:
        yield server


def _run_browser_tests(server, files: list[str], tmp_path: Path) -> None:
    """node --test over ``files`` (relative to web/) against ``server``; asserts they pass."""
    report = tmp_path / "report.json"
    # the server wants its token (docs/rig.md, Security): tests/editor_token.mjs opens the page at
    # the address with ?token= and adds the header to the tests' own REST calls
    preload = (Path(__file__).parent / "editor_token.mjs").as_uri()
    env = {**os.environ, "BETWEENER_URL": server.url, "BETWEENER_TOKEN": server.token,
           "BETWEENER_EDITOR_URL": server.editor_url, **server.env,
           "NODE_OPTIONS": f"{os.environ.get('NODE_OPTIONS', '')} --import={preload}".strip(),
           "CHROMIUM": CHROMIUM, "BETWEENER_REPORT": str(report), "BETWEENER_PYTHON": sys.executable,
           "BETWEENER_SCREENSHOTS": os.environ.get("BETWEENER_SCREENSHOTS", str(tmp_path / "screenshots"))}
    assert files, "no browser tests in web/tests"
    # one file at a time: they share one server and its projects folder (the autosave project)
    run = subprocess.run(["node", "--test", "--test-concurrency=1", "--test-reporter=spec", *files], cwd=WEB, env=env,
                         capture_output=True, text=True, timeout=900)
    print(run.stdout[-20000:])
    if report.exists():
        print("browser figures:", json.dumps(json.loads(report.read_text())))
    assert run.returncode == 0, run.stdout[-8000:] + run.stderr[-4000:]


def test_editor_in_browser(editor_server, tmp_path):
    _run_browser_tests(editor_server, sorted(str(p.relative_to(WEB)) for p in (WEB / "tests").glob("*.test.mjs")),
                       tmp_path)


def test_editor_animates_a_character_in_browser(tmp_path):
    """Issue 19: the editor on ``betweener serve --character`` (a Mixamo-named skeleton of 65 bones)."""
    _browser_ready()
    with running_server(tmp_path, "--character", str(ROOT / "tests/data/mixamo_tpose.bvh")) as server:
        _run_browser_tests(server, ["tests/character/character.test.mjs"], tmp_path)


def test_edit_serves_the_editor_and_prints_its_address(tmp_path):
    proc, port, runtime = start_server(tmp_path, "--no-browser", command="edit")
    try:
        line = proc.stdout.readline()  # printed once the server accepts connections
        server = wait_for(proc, port, runtime)
        assert f"http://127.0.0.1:{port}/?token={server.token}" in line  # the address the browser opens
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()  # no token needed
        assert "<title>Betweener" in page and "/assets/" in page
        with pytest.raises(urllib.error.HTTPError) as refused:  # but the API wants it
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/info", timeout=10)
        assert refused.value.code == 401
        assert "joints" in server.get("/api/info")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
