# A site description for `fieldcal simulate SITE.yaml --out DIR` (and what `fieldcal demo`
# simulates): the hall of the seed experiment (Yu et al. 2017, tables 1, 2 and 5).
# True assembly coordinates in mm; station poses are T_assembly_from_station: position (mm)
# and intrinsic ZXY Euler angles (alpha about z, beta about x', gamma about y'') in degrees.
# level: levelled (the campaign says levelled: true; beta = gamma = 0), up (the campaign gets
# the gravity-up vector in the station frame, as an electronic level would give) or none.
# format: sa | faro | csv | xlsx | xyz; files: per-round or single (rounds as repeated names).
campaign: DEMO-SEED-HALL
site: Seed hall (simulated), internal/external regional space
operator: {id: demo, name: Demo Operator}
# The instrument model (standard uncertainties, k = 1; docs/uncertainty.md) is written into
# campaign.yaml and the noise is drawn from it: an AT901-class tracker (docs/methods.md §10: 3 urad
# angles, 7.5 um transverse, 5 um + 0.4 ppm distance) and a 0.5 arcsec level, both simulated
# values chosen for the demo, not a datasheet.
instrument: {model: Leica AT901 (simulated), serial: SIM-0001, sigma_hz_arcsec: 0.62,
             sigma_v_arcsec: 0.62, sigma_transverse_mm: 0.0075, sigma_d_mm: 0.005,
             sigma_d_ppm: 0.4, sigma_level_arcsec: 0.5}
seed: 6
rounds: 3
noise: {model: instrument}     # draw from the instrument model; none: noise-free
points:
  TB1: [500.0, 0.0, 5000.0]     # direction points (not published in the seed; placed on x)
  TB2: [5500.0, 0.0, 5000.0]
  ERS1: [2021.43, -1560.37, 3483.62]
  ERS2: [1771.01, 1498.50, 3498.39]
  ERS3: [5348.94, 1849.68, 3587.31]
  ERS4: [5445.20, -1574.49, 3545.40]
  ERS5: [484.85, -942.59, 4477.67]
  ERS6: [436.95, 917.72, 4487.41]
  ERS7: [7563.59, 1143.83, 4499.35]
  ERS8: [7613.02, -722.20, 4488.23]
  P1: [1427.88, 873.13, 2847.07]
  P2: [1896.34, -332.54, 2844.95]
  P3: [5560.69, 975.31, 2845.05]
  P4: [6550.20, -481.54, 2846.80]
procedures:
  # auto: the round tolerances are what the instrument model predicts for this geometry at
  # 1 % false-fail per step (docs/uncertainty.md); the seed's fixed 0.05 / 0.10 mm are the
  # recipes' defaults, and each run states how often an honest campaign fails them
  - run: external-field
    parameters: {origin: [3000.0, 0.0, 5000.0], rounds: 3, round_tol_mm: auto}
  - run: inner-field-multipoint
    parameters: {round_tol_mm: auto}
  - run: inner-field-two-point-level
    parameters: {round_tol_mm: auto}
  - run: inner-field-two-station
    parameters: {round_tol_mm: auto}
  - run: consistency-check
stations:
  - {procedure: external-field, station: OUT, position: [3000.0, -4200.0, 3200.0],
     rotation_zxy_deg: [30.0, 0.0, 0.0], level: levelled,
     sees: [TB1, TB2, ERS1, ERS2, ERS3, ERS4], format: sa}
  - {procedure: inner-field-multipoint, station: IN, position: [3600.0, 150.0, 3900.0],
     rotation_zxy_deg: [37.0, 0.02, -0.015], level: none,
     sees: [ERS1, ERS2, ERS3, ERS4, ERS5, ERS6, ERS7, ERS8], format: faro}
  - {procedure: inner-field-two-point-level, station: IN, position: [3300.0, 0.0, 3900.0],
     rotation_zxy_deg: [-20.0, 0.0, 0.0], level: levelled,
     sees: [TB1, TB2, ERS5, ERS6, ERS7, ERS8], format: csv, files: single}
  - {procedure: inner-field-two-station, station: A, position: [2300.0, 300.0, 3900.0],
     rotation_zxy_deg: [75.0, 0.01, 0.02], level: none,
     sees: [ERS5, ERS6, ERS7, ERS8, TB1], format: xlsx}
  - {procedure: inner-field-two-station, station: B, position: [4700.0, -300.0, 3900.0],
     rotation_zxy_deg: [140.0, 0.012, -0.008], level: up,
     sees: [ERS5, ERS6, ERS7, ERS8, TB2], format: xyz}
  - {procedure: consistency-check, station: OUT, position: [3800.0, -4000.0, 2600.0],
     rotation_zxy_deg: [10.0, 0.0, 0.0], level: none,
     sees: [ERS1, ERS2, ERS3, ERS4, P1, P2, P3, P4], format: sa, files: single}
  - {procedure: consistency-check, station: IN, position: [3800.0, 200.0, 3600.0],
     rotation_zxy_deg: [-60.0, 0.0, 0.0], level: none,
     sees: [ERS5, ERS6, ERS7, ERS8, P1, P2, P3, P4], format: csv}
