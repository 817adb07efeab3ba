"""``femtools view PATH``: serve a report on 127.0.0.1 and open it in the browser.

PATH is a report folder (``index.html`` and ``report.json``), a report's ``index.html``, or an
output folder holding ``qa/index.html`` (fit, track) or ``report/index.html`` (batch, build). The
report folder's parent is served (the standard library's ``http.server``, this machine only), so
the links a report makes to its output (``../overlay.mp4``, a batch's ``../jobs/...``) work too.
Reports open from ``file://`` as well; serving them is for browsers or set-ups that restrict
``file://`` pages.
"""

from __future__ import annotations

from pathlib import Path

import click

from femtools_cli.errors import handle_errors


@click.command("view")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="TCP port on 127.0.0.1; 0 picks a free one.")
@click.option("--no-browser", is_flag=True, help="Only print the URL; do not open a browser.")
@handle_errors
def command(path: Path, port: int, no_browser: bool) -> None:
    """Serve the report PATH on 127.0.0.1 and open it in the browser; Ctrl-C stops.

    PATH: a report folder, its index.html, or an output folder holding qa/index.html or
    report/index.html. The report folder's parent is served, so its links into the output work.
    """
    import webbrowser

    from femtools.reporting.serve import find_report, report_server

    page = find_report(path)
    server, url = report_server(page, port)
    root = page.parent.parent
    click.echo(f"view: serving {root} at {url} (Ctrl-C stops)")
    try:
        if not no_browser:
            webbrowser.open(url)
        server.serve_forever()
    except KeyboardInterrupt:
        click.echo("view: stopped")
    finally:
        server.server_close()
