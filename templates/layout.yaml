# A station layout for `fieldcal layout compare --layout templates/layout.yaml`.
# Copy and edit. Coordinates may be in any right-handed frame: fieldcal expresses them in the
# 3-2-1 datum of the first four stations (M1 origin, M2 on +x, M3 in the xy plane, M4 z > 0).
# At least 4 stations; more are solved by least squares.
name: tri-rectangular-6m
unit: mm            # mm or m
stations:
  M1: [0, 0, 0]
  M2: [6000, 0, 0]
  M3: [0, 4500, 0]
  M4: [0, 0, 3500]
  M5: [6000, 4500, 1500]
