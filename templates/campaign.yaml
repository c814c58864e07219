# fieldcal campaign manifest. Edit the names and paths, then: fieldcal run THIS_FOLDER
# Lengths in mm. Paths are relative to this folder. Keys are a contract: they stay stable.
campaign: HULL-3                         # campaign id (short, unique)
site: Hull block 3, bay 2                # free text
operator: {id: jqi, name: Jane Q. Inspector}
instrument: {model: Leica AT901, serial: "392108"}
# allow_outside: true                    # only if exports must be read from outside this folder

procedures:                              # run in this order
  - run: external-field                  # a shipped recipe name, or a path to a recipe file
    parameters: {origin: [3000, 0, 5000], rounds: 3}
    stations:
      OUT:                               # station names are the recipe's
        levelled: true                   # or: level: {up: [ux, uy, uz]}  (gravity-up, station frame)
                                         # or: level: {tilt_x: 0.012, tilt_y: -0.004, unit: mrad}
        # Tilts need their unit (mrad, urad, arcsec, deg, mm/m); beyond 3 mrad is refused.
        # Signs: right-hand rotations of the station about its own x and y axes, looking
        # along the axis (into the page):
        #     tilt_y > 0:   z  z'              tilt_x > 0:   z  z'
        #                   | /                              | /
        #               ----+----> x                  y <----+----
        #     +X side down, z' tips to +X      +Y side up, z' tips to -Y
        exports: [exports/out-r1.txt, exports/out-r2.txt, exports/out-r3.txt]
        format: sa                       # optional; otherwise auto-detected
        # units: mm                      # for exports that do not state their units
        # rename: {"Point 1": ERS1}      # export names -> campaign names

  - run: inner-field-multipoint          # method 1: station inside located on ERS1-ERS4
    stations:
      IN:
        exports: [exports/in-mp.txt]     # one file with repeated names holds all rounds

  - run: inner-field-two-point-level     # method 2: levelled station inside sees TB1 and TB2
    stations:
      IN:
        levelled: true
        exports: [exports/in-tpl.txt]

  - run: inner-field-two-station         # method 3: station A (inner ERS + TB1), levelled B (inner ERS + TB2)
    stations:
      A: {exports: [exports/in-a.txt]}
      B: {levelled: true, exports: [exports/in-b.txt]}

  - run: consistency-check               # check points P1-P4 from outside and from inside
    parameters: {mean_tol_mm: 0.10, all_tol_mm: 0.15}
    stations:
      OUT: {exports: [exports/check-out.txt]}
      IN: {exports: [exports/check-in.txt]}
