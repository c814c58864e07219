"""The consistency charts: deviations per check point and axis, one bar series per method,
with the tolerance drawn as dashed lines (docs/report.md).

People look before they read: the first chart shows the signed mean differences
(inside - outside) against +/- mean_tol, so a systematic shift of one method stands out; the
second the largest mutual differences against all_tol. The axis labels sit below the plot
("low"), never across the bars. The charts read a data block written on the sheet below them.
"""

from __future__ import annotations

from fieldcal.report.workbook import MM, Sheet

AXES = ("x", "y", "z")
CHART_ROWS = 28  # rows a chart covers (12 cm high; rows are 12.8-15 pt), one chart a page


def _ref(title: str, c1: int, r1: int, c2: int, r2: int):
    from openpyxl.chart import Reference
    from openpyxl.utils import get_column_letter as L
    from openpyxl.utils import quote_sheetname

    return Reference(range_string=f"{quote_sheetname(title)}!${L(c1)}${r1}:${L(c2)}${r2}")


def add_charts(sh: Sheet, methods: dict, mean_tol: float | None, all_tol: float | None) -> None:
    from openpyxl.chart import BarChart, LineChart

    names = list(methods)
    points = list(next(iter(methods.values()))["points"])
    specs = (("mean_diff", "mean inside - outside", mean_tol, True,
              "Mean difference inside - outside per check point and axis (mm), tolerance +/- mean_tol"),
             ("max_diff", "largest mutual difference", all_tol, False,
              "Largest mutual difference per check point and axis (mm), tolerance all_tol"))
    sh.page_break()
    at = sh.row
    sh.row += 2 * CHART_ROWS + 2
    sh.breaks.append(at + CHART_ROWS)
    sh.page_break()
    blocks = []
    for key, what, tol, both, _ in specs:
        sh.caption(f"Chart data: {what} (mm)")
        tol_heads = ([f"+{'mean_tol' if both else 'all_tol'}"] + (["-mean_tol"] if both else [])
                     if tol is not None else [])
        head = sh.line(["Point / axis", None, *names, *tol_heads], style=None, bold=True)
        for p in points:
            for a, ax in enumerate(AXES):
                tols = ([tol] + ([-tol] if both else [])) if tol is not None else []
                sh.line([f"{p} {ax}", None, *[methods[m]["points"][p][key][a] for m in names],
                         *tols], [None, None] + [MM] * (len(names) + len(tols)))
        blocks.append((head, sh.row - 1, len(tol_heads)))
        sh.skip()
    for i, ((head, last, ntol), spec) in enumerate(zip(blocks, specs)):
        chart = BarChart()
        chart.type = "col"
        chart.grouping = "clustered"
        chart.title = spec[4]
        chart.y_axis.title = "mm"
        chart.x_axis.title = "check point and axis"
        chart.y_axis.numFmt = "0.000"
        chart.height, chart.width = 12, 26
        chart.legend.position = "b"
        chart.add_data(_ref(sh.name, 3, head, 2 + len(names), last), titles_from_data=True)
        cats = _ref(sh.name, 1, head + 1, 1, last)
        chart.set_categories(cats)
        chart.x_axis.tickLblPos = "low"  # labels below the plot, not over negative bars
        # openpyxl hides axes by default (delete=True) in recent versions; show them
        chart.x_axis.delete = False
        chart.y_axis.delete = False
        if ntol:
            line = LineChart()
            c0 = 3 + len(names)
            line.add_data(_ref(sh.name, c0, head, c0 + ntol - 1, last), titles_from_data=True)
            line.set_categories(cats)
            for s in line.series:
                s.smooth = False
                s.marker.symbol = "none"
                s.graphicalProperties.line.solidFill = "C62828"
                s.graphicalProperties.line.dashStyle = "dash"
                s.graphicalProperties.line.width = 22000
            chart += line
        sh.charts.append((chart, f"A{at + i * (CHART_ROWS + 1)}"))


SCATTER_COLOURS = ("1F4E79", "C62828", "2E7D32")


def add_scatter(sh: Sheet, anchor_row: int, title: str, x_title: str, y_title: str,
                x_col: int, y_cols: list[int], head: int, last: int, height_cm: float = 7.0) -> None:
    """A scatter chart (markers only) of columns ``y_cols`` against ``x_col`` of the data block
    rows head+1..last (row ``head`` holds the series names), anchored at ``anchor_row``."""
    from openpyxl.chart import ScatterChart, Series
    from openpyxl.chart.data_source import StrRef
    from openpyxl.chart.series import SeriesLabel
    from openpyxl.chart.shapes import GraphicalProperties
    from openpyxl.utils import get_column_letter as L
    from openpyxl.utils import quote_sheetname

    chart = ScatterChart()
    chart.title = title
    chart.style = 13
    chart.x_axis.title = x_title
    chart.y_axis.title = y_title
    chart.y_axis.numFmt = "0.00"
    chart.height, chart.width = height_cm, 24
    chart.legend.position = "b"
    chart.x_axis.delete = False
    chart.y_axis.delete = False
    chart.y_axis.tickLblPos = "low"  # labels at the edges, not across the points
    chart.x_axis.tickLblPos = "low"
    chart.x_axis.numFmt = "0.0"  # not the data block's unit text
    xs = _ref(sh.name, x_col, head + 1, x_col, last)
    for c, colour in zip(y_cols, SCATTER_COLOURS):
        s = Series(_ref(sh.name, c, head + 1, c, last), xs)
        s.tx = SeriesLabel(strRef=StrRef(f"{quote_sheetname(sh.name)}!${L(c)}${head}"))
        s.marker.symbol = "circle"
        s.marker.size = 5
        s.marker.graphicalProperties = GraphicalProperties(solidFill=colour)
        s.marker.graphicalProperties.line.solidFill = colour
        s.graphicalProperties.line.noFill = True
        chart.series.append(s)
    sh.charts.append((chart, f"A{anchor_row}"))
