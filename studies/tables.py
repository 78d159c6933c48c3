"""The report's tables: rows of paper / this project / ratio / note, and their Markdown."""

from __future__ import annotations

__all__ = ["row", "table_markdown"]


def row(quantity, paper, project, note=""):
    """One report row: the paper's value, this project's, their ratio (numbers) or whether they agree."""
    if isinstance(paper, (int, float)) and isinstance(project, (int, float)) and paper:
        compare = f"{project / paper:.3g}x"
    elif paper is None:
        compare = "-"
    else:
        compare = "same" if paper == project else "differs"
    return {"quantity": quantity, "paper": paper, "project": project, "compare": compare, "note": note}


def table_markdown(title, rows):
    """A section's rows; with a `realized` column when any row has what the plant made of the plan."""
    realized = any("realized" in r for r in rows)
    header = "| quantity | paper | this project | ratio | note |"
    if realized:
        header = "| quantity | paper | this project (plan) | realized on the FMU | ratio | note |"
    lines = [f"### {title}", "", header, "|---" * (6 if realized else 5) + "|"]
    for r in rows:
        values = (r["paper"], r["project"], r.get("realized")) if realized else (r["paper"], r["project"])
        show = [f"{v:.4g}" if isinstance(v, float) else "-" if v is None else str(v) for v in values]
        lines.append(f"| {r['quantity']} | " + " | ".join(show) + f" | {r['compare']} | {r['note']} |")
    return "\n".join(lines) + "\n"
