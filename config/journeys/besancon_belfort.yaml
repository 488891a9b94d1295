# The default journey: Besançon Franche-Comté TGV -> Belfort-Montbéliard TGV, stop to stop.
# The scheduled running time is what a timetable would give: the minimum running time of the
# bundled train on the bundled line (1067 s, `train-advisory simulate --minimum-time`) plus a
# usual margin, rounded to the minute: 19 min = 1140 s, a 6.9 % margin. A test keeps the margin
# within 5-12 % if the model or the data change.
journey_id: besancon_belfort
line_id: lgv_rhin_rhone_est
train_id: tgv_dasye
from: Besancon Franche-Comte TGV
to: Belfort-Montbeliard TGV
scheduled_running_time_s: 1140
