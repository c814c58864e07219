# The seed experiment's hall: reference values typed in from the paper (fieldcal/app/seedhall.py
# names the source). Assembly frame, mm. Every value is a float; read by fieldcal/app/seedhall.py.

# M, the midpoint of TB1 and TB2, is assigned this position
ORIGIN_M_MM: [3000.0, 0.0, 5000.0]

# Table 1: outer ERS, mean of 3 rounds; max abs deviation per axis
OUTER_ERS_MM:
  ERS1: [2021.43, -1560.37, 3483.62]
  ERS2: [1771.01, 1498.5, 3498.39]
  ERS3: [5348.94, 1849.68, 3587.31]
  ERS4: [5445.2, -1574.49, 3545.4]
OUTER_ERS_MAXDEV_MM:
  ERS1: [0.02, 0.02, 0.01]
  ERS2: [0.03, 0.04, 0.03]
  ERS3: [0.03, 0.03, 0.05]
  ERS4: [0.0, 0.01, 0.05]

# Table 2: inner ERS by method 1 (multi-point positioning)
INNER_ERS_MM:
  ERS5: [484.85, -942.59, 4477.67]
  ERS6: [436.95, 917.72, 4487.41]
  ERS7: [7563.59, 1143.83, 4499.35]
  ERS8: [7613.02, -722.2, 4488.23]
# Tables 3 and 4: the same points by methods 2 and 3 (table 4's ERS7 y/z look like typos)
INNER_ERS_METHOD2_MM:
  ERS5: [484.83, -942.54, 4477.71]
  ERS6: [436.92, 917.77, 4487.46]
  ERS7: [7563.56, 1143.89, 4499.39]
  ERS8: [7613.0, -722.17, 4488.27]
INNER_ERS_METHOD3_MM:
  ERS5: [484.88, -942.53, 4477.75]
  ERS6: [436.96, 917.78, 4487.47]
  ERS7: [7563.62, 1143.12, 4500.98]
  ERS8: [7612.99, -722.2, 4488.29]

# Table 5: check points measured from outside
CHECK_POINTS_MM:
  P1: [1427.88, 873.13, 2847.07]
  P2: [1896.34, -332.54, 2844.95]
  P3: [5560.69, 975.31, 2845.05]
  P4: [6550.2, -481.54, 2846.8]

# Direction points (not published; demo placement on the x axis through M, 5 m apart)
DIRECTION_POINTS_MM:
  TB1: [500.0, 0.0, 5000.0]
  TB2: [5500.0, 0.0, 5000.0]

# Table 7 / text: the seed's headline consistency figures
SEED_MAX_INCONSISTENCY_MM: 0.14
SEED_MAX_MEAN_DIFF_MM: 0.1

# Table 7: inside - outside per method and check point: [|mean difference| per axis, the
# largest mutual difference among the 6 measurements per axis], each (dx, dy, dz), mm.
SEED_TABLE7_MM:
  multipoint:
    P1: [[0.05, 0.04, 0.01], [0.06, 0.05, 0.09]]
    P2: [[0.03, 0.01, 0.01], [0.05, 0.06, 0.06]]
    P3: [[0.03, 0.04, 0.02], [0.07, 0.09, 0.06]]
    P4: [[0.03, 0.0, 0.02], [0.03, 0.03, 0.07]]
  two-point-level:
    P1: [[0.02, 0.01, 0.04], [0.04, 0.03, 0.07]]
    P2: [[0.02, 0.06, 0.04], [0.03, 0.09, 0.07]]
    P3: [[0.07, 0.1, 0.04], [0.1, 0.14, 0.08]]
    P4: [[0.05, 0.07, 0.04], [0.05, 0.08, 0.07]]
  two-station:
    P1: [[0.04, 0.0, 0.05], [0.06, 0.05, 0.11]]
    P2: [[0.04, 0.06, 0.06], [0.06, 0.1, 0.09]]
    P3: [[0.04, 0.08, 0.04], [0.06, 0.13, 0.07]]
    P4: [[0.06, 0.02, 0.03], [0.07, 0.06, 0.06]]
