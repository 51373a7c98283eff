"""workloopR's numbers on its example recordings, as the tests compare against them.

Source of every number: workloopR 1.1.4 (github.com/ropensci/workloopR, commit 2ed0f7f) run
in R 4.2.2 with signal 1.8-1 (github.com/cran/signal, commit 5eff0e4) and pracma 2.4.2
(Debian's r-cran-pracma), on the files of ``../shared/data/external/workloopr/`` (byte for byte
workloopR's ``inst/extdata``); the commands and their printed output are in
``docs/analysis.md``. Where workloopR documents the same numbers itself, that is said:

- ``analyze_workloop`` with ``cycle_def = "lo"``, cycles 4:6, after ``fix_GR(GR = 2)``: printed
  in its vignette "Analyzing work loop experiments" as rendered on its site
  (``docs/articles/Analyzing-workloops.html``): work 0.003007098, 0.003282334, 0.003601049 J,
  net power 0.09085517, 0.09870268, 0.09812219 W;
- cycles 2:4 (``"lo"``, gear ratio 1, which changes neither): ``tests/testthat/
  test-analyze-workloop.R``: work 0.002263076, 0.002708145, 0.003007098 J, net power
  0.06903262, 0.08220278, 0.09085517 W;
- ``isometric_timing`` of ``tetanus.ddf`` (defaults) and of ``twitch.ddf`` (43, 34):
  ``tests/testthat/test-isometric-timing.R``.

workloopR's rows are 1-based and it times row ``r`` at ``r / fs``: the sample that
``read_ddf`` of muscle_jax times at ``t`` it times at ``t + 1 / fs``. Its forces are in mN.
"""

#: ``select_cycles`` + ``analyze_workloop(GR = 1, simplify = TRUE)`` after ``fix_GR(GR = 2)``,
#: each definition with ``keep_cycles = 1:6``. ``boundary_rows``: the last row of each cycle
#: 0..total (1-based; cycle k is the rows after boundary k - 1 up to boundary k).
WORKLOOP_R = {
    "lo": {
        "boundary_rows": [101, 478, 835, 1192, 1549, 1906, 2278],
        "work_J": [
            0.001435319687,
            0.002263076378,
            0.002708145419,
            0.003007097800,
            0.003282333845,
            0.003601049129,
        ],
        "net_power_W": [
            0.03997354355,
            0.06903262296,
            0.08220278487,
            0.09085517249,
            0.09870267707,
            0.09812218803,
        ],
    },
    "p2p": {
        "boundary_rows": [210, 569, 926, 1283, 1640, 1997, 2278],
        "work_J": [
            0.001348450318,
            0.002417994568,
            0.002785396756,
            0.003147249500,
            0.003305743828,
            0.007154398788,
        ],
        "net_power_W": [
            0.03562707283,
            0.06585836343,
            0.07639783279,
            0.08661013712,
            0.09122521975,
            0.25393914978,
        ],
    },
    "t2t": {
        "boundary_rows": [101, 387, 744, 1101, 1458, 1815, 2172, 2369],
        "work_J": [
            0.003445947591,
            0.002673486015,
            0.003003147182,
            0.003076370262,
            0.003378496824,
            0.003591604961,
        ],
        "net_power_W": [
            0.11744599302,
            0.07256558756,
            0.08211633625,
            0.08437288429,
            0.09298654546,
            0.09905591985,
        ],
    },
}

#: Cycles 4, 5, 6 ("lo", gear ratio 2): R's ``trapezoidal_integration`` over each cycle's rows
#: and the row before (the opening boundary), i.e. the closed loop (``docs/analysis.md``,
#: ``diagnostic.R``).
WORKLOOP_R_CLOSED = {"work_J": [0.002964194052, 0.00323679395, 0.003554402193]}

#: ``isometric_timing``: times (s, workloopR's clock) and forces (mN).
TIMING_R = {
    "twitch.ddf": {
        "defaults": {
            "time_stim": 0.1002,
            "force_stim": 224.067,
            "time_peak": 0.1141,
            "force_peak": 412.4495,
            "time_rising_10": 0.1048,
            "force_rising_10": 244.389,
            "time_rising_90": 0.1107,
            "force_rising_90": 393.9015,
            "time_relaxing_90": 0.1198,
            "force_relaxing_90": 394.063,
            "time_relaxing_50": 0.1311,
            "force_relaxing_50": 318.2585,
        },
        "rising=43, relaxing=34": {
            "time_stim": 0.1002,
            "force_stim": 224.067,
            "time_peak": 0.1141,
            "force_peak": 412.4495,
            "time_rising_43": 0.1066,
            "force_rising_43": 307.1295,
            "time_relaxing_34": 0.1375,
            "force_relaxing_34": 288.4205,
        },
        "rising=25,50,75, relaxing=75,50,25": {
            "time_stim": 0.1002,
            "force_stim": 224.067,
            "time_peak": 0.1141,
            "force_peak": 412.4495,
            "time_rising_25": 0.1057,
            "force_rising_25": 273.743,
            "time_rising_50": 0.107,
            "force_rising_50": 321,
            "time_rising_75": 0.1087,
            "force_rising_75": 366.1605,
            "time_relaxing_75": 0.1241,
            "force_relaxing_75": 365.5155,
            "time_relaxing_50": 0.1311,
            "force_relaxing_50": 318.2585,
            "time_relaxing_25": 0.143,
            "force_relaxing_25": 271.808,
        },
    },
    "tetanus.ddf": {
        "defaults": {
            "time_stim": 0.1002,
            "force_stim": 141.0045,
            "time_peak": 0.1364,
            "force_peak": 2626.289,
            "time_rising_10": 0.1097,
            "force_rising_10": 395.9985,
            "time_rising_90": 0.1282,
            "force_rising_90": 2383.3865,
        },
        "rising=25,50,75": {
            "time_stim": 0.1002,
            "force_stim": 141.0045,
            "time_peak": 0.1364,
            "force_peak": 2626.289,
            "time_rising_25": 0.1135,
            "force_rising_25": 763.4095,
            "time_rising_50": 0.1184,
            "force_rising_50": 1391.462,
            "time_rising_75": 0.1236,
            "force_rising_75": 2013.873,
        },
    },
}
