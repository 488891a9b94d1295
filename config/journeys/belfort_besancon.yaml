# The return journey: Belfort-Montbéliard TGV -> Besançon Franche-Comté TGV, stop to stop, towards
# decreasing chainage (the line file describes the line from Villers-lès-Pots to Petit-Croix; a
# train running back sees its gradients with the other sign and its limits, curves and tunnels
# mirrored). The minimum running time of the bundled train this way is 1053 s (`train-advisory
# simulate --journey config/journeys/belfort_besancon.yaml --minimum-time`); the timetable gives
# 19 min = 1140 s, an 8.3 % margin. A test keeps the margin within 5-12 %.
journey_id: belfort_besancon
line_id: lgv_rhin_rhone_est
train_id: tgv_dasye
from: Belfort-Montbeliard TGV
to: Besancon Franche-Comte TGV
scheduled_running_time_s: 1140
