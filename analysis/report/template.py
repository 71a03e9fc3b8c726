"""The campaign report's HTML page: one self-contained file (inline CSS, no scripts, no external URLs).

Kept as a Python string rather than a package-data file so that an installed wheel needs nothing
but the modules. ``string.Template`` placeholders: ``$title``, ``$subtitle``, ``$version``,
``$body``; the builder HTML-escapes every value it puts in.
"""

from __future__ import annotations

from string import Template

PAGE = Template(r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="phenorig $version">
<title>$title</title>
<link rel="icon" href="data:,">
<style>
  :root { --fg: #1d2a1f; --muted: #5b6b5e; --line: #d6ded7; --ok: #2b7a3d; --bad: #b03a2e; --warn: #a66f00; --bg2: #f3f6f3; }
  * { box-sizing: border-box; }
  body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--fg); margin: 0; background: #fff; }
  header { background: #1f4d2b; color: #fff; padding: 18px 28px; }
  header h1 { margin: 0 0 4px; font-size: 22px; }
  header p { margin: 0; opacity: .85; }
  main { padding: 8px 28px 40px; max-width: 1400px; }
  nav { margin: 12px 0; }
  nav a { margin-right: 14px; color: var(--ok); }
  h2 { border-bottom: 2px solid var(--line); padding-bottom: 4px; margin-top: 32px; }
  h3 { margin: 20px 0 8px; }
  .cards { display: flex; flex-wrap: wrap; gap: 12px; margin: 14px 0; }
  .card { background: var(--bg2); border: 1px solid var(--line); border-radius: 6px; padding: 10px 16px; min-width: 120px; }
  .card b { display: block; font-size: 22px; }
  .card span { color: var(--muted); font-size: 12px; }
  table { border-collapse: collapse; margin: 8px 0 16px; font-size: 13px; }
  th, td { border: 1px solid var(--line); padding: 3px 8px; text-align: right; white-space: nowrap; }
  th { background: var(--bg2); position: sticky; top: 0; }
  td.t, th.t { text-align: left; }
  tr.failed td { background: #fbeae8; }
  tr.skipped td { color: var(--muted); }
  .scroll { max-height: 480px; overflow: auto; display: inline-block; max-width: 100%; }
  .status-ok { color: var(--ok); font-weight: 600; }
  .status-failed { color: var(--bad); font-weight: 600; }
  .status-skipped { color: var(--muted); font-weight: 600; }
  .warn { color: var(--warn); font-weight: 600; }
  .grid { display: flex; flex-wrap: wrap; gap: 14px; }
  figure { margin: 0; border: 1px solid var(--line); border-radius: 6px; padding: 6px; background: #fff; }
  figure img { display: block; max-width: 520px; height: auto; }
  figure.small img { max-width: 260px; }
  figcaption { color: var(--muted); font-size: 12px; margin-top: 4px; max-width: 520px; }
  pre { background: var(--bg2); border: 1px solid var(--line); padding: 8px; overflow: auto; font-size: 12px; max-width: 100%; }
  details { margin: 6px 0; }
  summary { cursor: pointer; }
  .muted { color: var(--muted); }
  .error { color: var(--bad); white-space: pre-wrap; text-align: left; }
</style>
</head>
<body>
<header>
  <h1>$title</h1>
  <p>$subtitle</p>
</header>
<main>
$body
</main>
</body>
</html>
""")
