"""Write a sample sheet as Excel does, with openpyxl (independent of haulm).

Usage: write_xlsx.py OUT.xlsx {good,bad}

Header in row 2 (row 1 is a title, as technicians' sheets often have: it is blank here so
the first non-empty row is the header), dates as real date cells (Excel serial numbers
with a date format), weights as numbers. `bad` makes S02's dry weight exceed its fresh
weight (row 4, column E).
"""

import datetime
import sys

from openpyxl import Workbook


def main():
    out, mode = sys.argv[1], sys.argv[2]
    wb = Workbook()
    ws = wb.active
    ws.title = "Prøver"
    ws.append([])
    ws.append(["sample_id", "plot_id", "date", "fresh_weight_g", "dry_weight_g",
               "before_scan", "after_scan", "note"])
    ws.append(["S01", "P1", datetime.date(2021, 8, 11), 612.5, 88.1,
               "before.mcap", "after.mcap", "to planter"])
    ws.append(["S02", "P1", datetime.date(2021, 8, 18), 700, 900 if mode == "bad" else 101.25,
               "before.mcap", "after.mcap"])
    for row in ws.iter_rows(min_row=3, min_col=3, max_col=3):
        for c in row:
            c.number_format = "DD-MM-YYYY"
    wb.save(out)


if __name__ == "__main__":
    main()
