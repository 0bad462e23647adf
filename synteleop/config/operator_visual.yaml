# The closed-loop human operator (synteleop.visual_operator.VisualFeedbackConfig),
# the same for every object. Times in seconds, lengths in metres; the rules are
# in the module's docstring and the README ("The closed-loop operator").
hold_open: true       # our open hand until closing starts, not the glove's resting posture
amplitude_from: open  # amplitude scales each closing joint's excursion from that open hand
delay_s: 0.2          # visuomotor delay (Keele & Posner 1968: 190-260 ms)
grasp_s: 0.4          # playing the fingers' part of the recorded movement (0.6 before 2026-12-24: README)
thumb_s: 1.2          # playing the thumb's part: the Allegro thumb needs it to tuck before it turns in
thumb_pace: even      # ... along its recorded path at an even speed (the glove's abduction jumps early)
close_rate: 2.0       # amplitude per second added while no grasp is seen
close_each_finger: false  # true: each finger closes further until it touches (five seeds: no gain, README)
max_amplitude: 3.0    # the most a person scales the recorded excursion (postures are clipped to human ranges anyway)
squeeze: 0.3          # amplitude added once a grasp is seen
squeeze_s: 0.3        # ... over this long
slip_m: 0.005         # object motion in the palm seen as slip during the rise
slip_squeeze: 0.2     # amplitude added per slip seen
thumb_first: true     # the thumb's part of the movement first, then the fingers'
choose_by_size: true  # play a recorded movement whose hand ends at least as open as the object is wide
choose_opposed: true  # ... and whose thumb turns toward opposition (README: 4 of the 140 recorded ones do not)
opposed_rad: 0.05     # ... by more than this: the CMC rotation's last sample beyond its first
