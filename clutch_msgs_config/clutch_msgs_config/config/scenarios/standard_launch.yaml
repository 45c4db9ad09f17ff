name: standard_launch
description: >-
  Paper VI.4.2-4.3: standing start in first gear, engine at 100 rad/s, decoupling controller
  with gamma = 5; the paper reports lock-up at about 1.5 s with the engine never below 90 rad/s.
duration: 3.0
