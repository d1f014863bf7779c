"""mkdocs hooks: generate the CLI and configuration references from the code at build time.

Markers in a page's Markdown:

* ``<!-- fourierpc-help: VERB ... -->`` is replaced by the output of ``fourierpc VERB ... --help``
  (``<!-- fourierpc-help: -->`` gives the top-level help).
* ``<!-- fourierpc-configs -->`` is replaced by every shipped config: its description and its YAML.
"""

from __future__ import annotations

import functools
import re
import subprocess
import sys

_HELP = re.compile(r"<!--\s*fourierpc-help:(?P<args>[^>]*)-->")
_CONFIGS = re.compile(r"<!--\s*fourierpc-configs\s*-->")


@functools.cache
def _help(args: str) -> str:
    cmd = [sys.executable, "-m", "fourierpc", *args.split(), "--help"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=None)
    if out.returncode != 0:
        raise RuntimeError(f"docs hook: {' '.join(cmd)} failed:\n{out.stderr}")
    return out.stdout.rstrip()


def _configs() -> str:
    from fourierpc.cli.main import config_dir, list_configs

    parts = []
    for name, desc in list_configs().items():
        text = (config_dir() / name).read_text().rstrip()
        parts.append(f"### `{name}`\n\n{desc}\n\n```yaml\n{text}\n```\n")
    return "\n".join(parts)


def on_page_markdown(markdown: str, **kwargs: object) -> str:
    """Replace the reference markers of a page."""
    markdown = _HELP.sub(lambda m: f"```text\n{_help(m.group('args').strip())}\n```", markdown)
    if _CONFIGS.search(markdown):
        markdown = _CONFIGS.sub(lambda m: _configs(), markdown)
    return markdown
