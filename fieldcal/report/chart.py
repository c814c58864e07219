"""The consistency charts: deviations per check point and axis, one bar series per method.

People look before they read: the first chart shows the signed mean differences
(inside - outside), so a systematic shift of one method stands out; the second the largest
mutual differences against the tolerance. The charts read a data block written on the sheet.
"""

from __future__ import annotations

from fieldcal.report.workbook import MM, Sheet

AXES = ("x", "y", "z")


def add_charts(sh: Sheet, methods: dict, anchor_col: str = "Q") -> None:
    from openpyxl.chart import BarChart, Reference

    names = list(methods)
    points = list(next(iter(methods.values()))["points"])
    blocks = []
    for key, caption in (("mean_diff", "Chart data: signed mean difference inside - outside"),
                         ("max_diff", "Chart data: largest mutual difference")):
        sh.caption(caption)
        head = sh.header(["Point / axis", *names])
        for p in points:
            for a, ax in enumerate(AXES):
                sh.line([f"{p} {ax}", *[methods[m]["points"][p][key][a] for m in names]],
                        [None] + [MM] * len(names))
        blocks.append((head, sh.row - 1))
        sh.skip()
    titles = ("Mean difference inside - outside per check point and axis (mm)",
              "Largest mutual difference per check point and axis (mm)")
    anchor_row = 3
    for (head, last), title in zip(blocks, titles):
        chart = BarChart()
        chart.type = "col"
        chart.grouping = "clustered"
        chart.title = title
        chart.y_axis.title = "mm"
        chart.x_axis.title = "check point and axis"
        chart.y_axis.numFmt = "0.000"
        chart.height, chart.width = 9, 22
        data = Reference(sh.ws, min_col=2, max_col=1 + len(names), min_row=head, max_row=last)
        cats = Reference(sh.ws, min_col=1, min_row=head + 1, max_row=last)
        chart.add_data(data, titles_from_data=True)
        chart.set_categories(cats)
        # openpyxl hides axes by default (delete=True) in recent versions; show them
        chart.x_axis.delete = False
        chart.y_axis.delete = False
        sh.ws.add_chart(chart, f"{anchor_col}{anchor_row}")
        anchor_row += 20
