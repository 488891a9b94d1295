# LGV Rhin-Rhône, eastern branch (first phase), in the direction Villers-lès-Pots -> Petit-Croix.
#
# Real (public data): the length (about 137.5 km from the Villers-lès-Pots junction, km 0, to
# Petit-Croix), the 320 km/h line speed, the positions of Besançon Franche-Comté TGV (km 51.9) and
# Belfort-Montbéliard TGV (near km 131), the Chavanne tunnel (km 115.1, 1970 m) and the Bois de la
# Faye covered trench (km 119.0, 170 m).
# Synthetic (the real profile is not public): every gradient and curve below, the start altitude,
# the lower limits at the two junctions and through the two stations, and the 300 km/h limit
# through the tunnel. They were written by hand to look like an LGV: gradients up to 35 permil
# over short ramps, radii of 4000 m and more, flat track through the stations.
line_id: lgv_rhin_rhone_est
name: LGV Rhin-Rhône (branche Est), Villers-lès-Pots - Petit-Croix
length_m: 137500
start_altitude_m: 200.0
gradients:      # [start_m, permil], + = uphill in the direction of travel
  - [0, 0.0]
  - [1500, 4.0]
  - [4000, -6.0]
  - [7500, 12.0]
  - [11000, -8.0]
  - [14500, 2.0]
  - [18000, 15.0]
  - [21000, -18.0]
  - [24500, 6.0]
  - [28000, 25.0]
  - [30500, -12.0]
  - [34000, -3.0]
  - [38000, 20.0]
  - [41500, -22.0]
  - [44000, 10.0]
  - [48000, 3.0]
  - [50500, 0.0]      # Besançon Franche-Comté TGV, flat through the station
  - [53300, -10.0]
  - [57000, 18.0]
  - [60500, 30.0]
  - [62500, -5.0]
  - [66000, -20.0]
  - [69000, 8.0]
  - [73000, -14.0]
  - [76500, 22.0]
  - [80000, 5.0]
  - [84000, -25.0]
  - [86500, -8.0]
  - [90000, 12.0]
  - [94000, 35.0]
  - [95500, 10.0]
  - [99000, -16.0]
  - [103000, 4.0]
  - [107000, 20.0]
  - [110000, -12.0]
  - [113500, 6.0]
  - [115100, 3.0]     # Chavanne tunnel
  - [117070, -9.0]
  - [121000, 14.0]
  - [124500, -6.0]
  - [127000, 2.0]
  - [129800, 0.0]     # Belfort-Montbéliard TGV, flat through the station
  - [132200, 8.0]
  - [135000, -4.0]
curves:         # [start_m, end_m, radius_m]; straight elsewhere
  - [5000, 7200, 6000]
  - [12000, 15500, 6250]
  - [22500, 25000, 4500]
  - [31000, 33500, 7000]
  - [39000, 42000, 5000]
  - [45500, 48000, 9000]
  - [58000, 61000, 5500]
  - [67000, 70500, 4000]
  - [77000, 79500, 6500]
  - [85000, 88000, 4200]
  - [96000, 99500, 8000]
  - [104000, 106500, 5000]
  - [111000, 114500, 4500]
  - [118000, 121500, 7500]
  - [125000, 128000, 10000]
speed_limits:   # [start_m, km/h], from start_m on
  - [0, 160]          # Villers-lès-Pots junction
  - [2500, 270]
  - [6000, 320]
  - [49800, 230]      # Besançon Franche-Comté TGV: turnouts to the platform tracks
  - [54000, 320]
  - [114500, 300]     # Chavanne tunnel and Bois de la Faye trench
  - [119500, 320]
  - [128500, 230]     # Belfort-Montbéliard TGV
  - [133500, 270]
  - [136000, 160]     # Petit-Croix junction
tunnels:        # [start_m, end_m] or [start_m, end_m, cross_section_m2]
  - [115100, 117070, 100.0]   # Chavanne tunnel (cross-section synthetic)
  - [119000, 119170, 100.0]   # Bois de la Faye covered trench (cross-section synthetic)
stations:       # [name, position_m]
  - [Villers-les-Pots, 0]
  - [Besancon Franche-Comte TGV, 51900]
  - [Belfort-Montbeliard TGV, 131000]
  - [Petit-Croix, 137500]
