# fieldcal report template: how a site brands its reports. Copy it, edit it, and pass it with
#   fieldcal report CAMPAIGN --template my-report-template.yaml
# (or name it in campaign.yaml:  report: {template: my-report-template.yaml}).
# Every value is shown as text on the Summary sheet; nothing here changes a number or a verdict.

# The company or laboratory name, shown at the top of the Summary sheet.
company: ""

# Title of the report (first line of the Summary sheet).
title: Laser-tracker accuracy field report

# A PNG or JPEG logo placed at the top right of the Summary sheet (cell H1), relative to
# this file; null for none. Needs the Pillow package installed (pip install pillow).
logo: null

# Your own cover fields, in order: label -> value. Shown under the campaign block.
cover_fields:
  Customer: ""
  Order / job number: ""
  Document number: ""

# A line at the bottom of the Summary sheet (e.g. the lab's accreditation statement).
footer: ""
