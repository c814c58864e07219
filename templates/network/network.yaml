# fieldcal network adjustment: fieldcal adjust network.yaml   (docs/network.md)
# Simulated: 4 levelled Leica AT500-class stations measuring 12 points, one scale bar table.
network: EXAMPLE-4
instrument: {model: leica-at500}     # or sigma_hz_arcsec, sigma_v_arcsec, sigma_transverse_mm, ...
stations:
  ST1:
    exports: [st1.csv]
    format: spherical
    angles: gon
    hz: ccw
    vertical: zenith
    units: m
    levelled: true
  ST2:
    exports: [st2.csv]
    format: spherical
    angles: gon
    hz: ccw
    vertical: zenith
    units: m
    levelled: true
  ST3:
    exports: [st3.csv]
    format: csv
    units: mm
    levelled: true
  ST4:
    exports: [st4.csv]
    format: csv
    units: mm
    levelled: true
datum:
  free: [P01, P02, P03, P04]        # or free: all | fixed: nominals.csv | station: ST1
distances: [scalebars.csv]
