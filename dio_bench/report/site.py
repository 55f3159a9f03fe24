"""``dio-bench site``: the leaderboards as a static site of self-contained HTML pages.

The pages are the generated Markdown (:func:`dio_bench.report.publish.publish`: the index with
the cross-scenario table, one page per scenario with its figures, tables and decided findings,
the findings, the analysis plan) and ``paper/REPORT.md``, converted with Python-Markdown, plus
a per-seed drill-down per scenario (every trial's row). Everything works from ``file://``: no
server, no CDN; the style and the one script (click a column head to sort a table) are inline.
Like the pages, the site comes from export rows only, so the same export gives the same bytes.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import pandas as pd

from dio_bench.export import atomic_write
from dio_bench.names import as_shipped

STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5rem auto; max-width: 96rem;
       padding: 0 1rem; color: #1b1b1b; line-height: 1.45; }
table { border-collapse: collapse; font-size: 0.8rem; margin: 0.8rem 0; display: block;
        overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.4rem; text-align: left; vertical-align: top; }
th { background: #f0f0f0; cursor: pointer; position: sticky; top: 0; }
th.sorted-asc::after { content: " ▲"; } th.sorted-desc::after { content: " ▼"; }
img { max-width: 100%; height: auto; border: 1px solid #ddd; }
nav { margin-bottom: 1rem; font-size: 0.9rem; } nav a { margin-right: 1rem; }
code { background: #f6f6f6; padding: 0 0.2rem; }
"""

#: click a column head to sort its table: by number where every cell starts with one
SCRIPT = """
function cellValue(row, i) {
  const cell = row.children[i]; const text = cell ? cell.textContent.trim() : "";
  const m = text.replace(/\\u2212/g, "-").match(/^[#(]?\\s*([-+]?[0-9][0-9,]*\\.?[0-9]*)/);
  return m ? parseFloat(m[1].replace(/,/g, "")) : text;
}
document.querySelectorAll("table").forEach(function (table) {
  const heads = table.querySelectorAll("thead th");
  heads.forEach(function (th, i) {
    th.addEventListener("click", function () {
      const body = table.tBodies[0]; const rows = Array.from(body.rows);
      const asc = !th.classList.contains("sorted-asc");
      heads.forEach(function (h) { h.classList.remove("sorted-asc", "sorted-desc"); });
      th.classList.add(asc ? "sorted-asc" : "sorted-desc");
      const numeric = rows.every(function (r) { return typeof cellValue(r, i) === "number"; });
      rows.sort(function (a, b) {
        const x = cellValue(a, i), y = cellValue(b, i);
        const c = numeric ? x - y : String(x).localeCompare(String(y));
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""

#: the figures a scenario's page shows, in this order (those :mod:`figures` wrote)
FIGURES = ("safety", "failures", "learning", "deployment")
#: the columns of a scenario's per-seed drill-down
SEED_COLUMNS = ["method", "rules", "beta", "tau", "algo", "seed", "train_failure",
                "deploy_success", "deploy_failure", "deploy_timeout", "convergence",
                "trial_id", "commit", "finished"]


def _links(text: str) -> str:
    """Markdown links between the generated pages, pointed at their HTML: ``X.md`` to
    ``X.html``, the paper's report to ``paper.html``."""
    text = text.replace("../paper/REPORT.md", "paper.html")
    text = text.replace("../leaderboards/", "")
    return re.sub(r"\]\(([^)/:]+)\.md\)", r"](\1.html)", text)


def html_page(title: str, markdown_text: str, nav: str) -> str:
    """A self-contained HTML page of Markdown text."""
    import markdown

    body = markdown.markdown(_links(markdown_text), extensions=["tables", "sane_lists"])
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
            f"{nav}\n{body}\n<script>{SCRIPT}</script>\n</body>\n</html>\n")


def _nav() -> str:
    return ("<nav><a href=\"index.html\">Leaderboards</a><a href=\"FINDINGS.html\">Findings"
            "</a><a href=\"analysis-plan.html\">Analysis plan</a><a href=\"paper.html\">"
            "The paper's claims</a><a href=\"knowledge-quality.html\">Knowledge quality</a>"
            "</nav>")


def seeds_markdown(name: str, g: pd.DataFrame) -> str:
    """A scenario's per-seed drill-down: every trial's row, by arm and seed."""
    cols = [c for c in SEED_COLUMNS if c in g.columns]
    rows = g.sort_values(["algo", "method", "beta", "seed"])[cols]
    lines = [f"# {name}: every trial", "",
             f"[The page](./{name}.full.md). One row per trial of the export (click a column "
             "head to sort).", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in rows.iterrows():
        lines.append("| " + " | ".join("" if pd.isna(v) else str(v) for v in r) + " |")
    return "\n".join(lines) + "\n"


def build(df: pd.DataFrame, out: Path, figures: bool = True) -> list[Path]:
    """Write the site of the export rows ``df`` into ``out``; ``out/index.html`` is its
    entry. Returns the HTML pages written."""
    from dio_bench.report.paper import report
    from dio_bench.report.publish import page_path, publish

    out = Path(out)
    publish(df, out, figures=figures)
    nav, written = _nav(), []
    sources = {p.stem: p.read_text() for p in sorted(out.glob("*.md"))}
    sources["paper"] = (report(df, "full") if (df["budget"] == "full").any()
                        else "# The paper's claims\n\nNo full-budget trials in this export.\n")
    for (name, budget), g in as_shipped(df).groupby(["name", "budget"], sort=True):
        stem = page_path(out, name, budget, "md").stem
        sources[f"{stem}.seeds"] = seeds_markdown(name, g)
        # each scenario's page links its drill-down and shows its figures
        if stem in sources:
            figs = [f"![{p.name.split('.')[-2]}]({p.name})" for kind in FIGURES
                    for p in [out / f"{stem}.{kind}.png"] if p.exists()]
            sources[stem] = sources[stem].replace(
                "\n", f"\n\n[Every trial of this page, seed by seed]({stem}.seeds.md)\n", 1)
            if figs:
                sources[stem] += "\n## Figures\n\n" + "\n\n".join(figs) + "\n"
    for stem, text in sources.items():
        target = out / ("index.html" if stem == "README" else f"{stem}.html")
        title = next((ln[2:] for ln in text.splitlines() if ln.startswith("# ")), stem)
        atomic_write(target, html_page(title, text, nav))
        written.append(target)
    return written
