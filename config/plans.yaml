version: 1
about: 'fivebar-plan output (issue 12): per contact case, the controller settings (SI, rad) for one roll-over from
  the Sec. 4.1 start, the limits they were made for, the result of re-simulating them, and where infeasible the
  evidence. See docs/planner.md.'
plans:
  A:
    feasible: true
    limits:
      mu: 0.6
      torque_limit: 6.0
      cond_limit: 200.0
      rate_hz: 1000.0
      duration: 3.0
    normal_force_margin: 2.0
    crest_rate_min: 0.3
    objective: actuator energy, J (int sum |tau_i omega_i| dt)
    params:
      strategy: switching
      kappa: 0.4716318695672246
      kappa_phi_g:
      - 1.3180830099335878
      - 1.4444396683642422
      - 1.5707963267948966
      kappa_values:
      - -0.5562765325765767
      - -0.13212312334136497
      - 0.4716318695672246
      kp: 189.5326092416534
      kd: 27.534168535959346
      theta_ref:
      - 5.026336305042709
      - 1.8849555921538759
      - 1.2566370614359172
      - 1.0292625494716259
      switch_phi_g: 1.2522493831904848
      switch_delay: 0.0
      cog_joint: 2
      cog_kp: 182.097520783003
      cog_kd: 21.20369907363488
      cog_ref: 2.033465216343202
      kappa_ramp: 0.03046218304920035
    vector:
      kappa_0: -0.556277
      kappa_1: -0.132123
      kappa_2: 0.471632
      switch_phi_g_deg: 71.748605
      switch_delay: 0.0
      ref_a_deg: -0.012143
      ref_b_deg: -13.0276
      shape_kp: 189.532609
      cog_kp: 182.097521
      cog_kd: 21.203699
      cog_ref_deg: 8.508975
      kappa_ramp: 0.030462
    result:
      end: landed
      t_end: 1.045
      passed_90deg: true
      max_phi_g_deg: 127.25
      peak_torque_commanded: 5.601
      min_normal_force: 35.196
      friction_used: 0.2107
      max_cond: 11.64
      energy: 0.7351
      saturated_steps: 0
      singular_steps: 0
      margins:
        goal: 1.0
        crest_rate: 0.00134
        torque: 0.0665
        normal_force: 0.59786
        friction: 0.25839
        cond: 0.94182
      binding: crest_rate
    search:
      method: 'scipy.optimize: differential_evolution, then Nelder-Mead polish'
      seed: 12
      warm_start: true
      evaluations: 600
      seconds: 118.4
      cog_joints:
      - 2
      - 1
      - 3
      - 4
      region:
        kappa_0:
        - -1.5
        - 1.5
        kappa_1:
        - -1.5
        - 1.5
        kappa_2:
        - -1.5
        - 1.5
        switch_phi_g_deg:
        - 60.0
        - 120.0
        switch_delay:
        - 0.0
        - 0.3
        ref_a_deg:
        - -60.0
        - 60.0
        ref_b_deg:
        - -60.0
        - 60.0
        shape_kp:
        - 5.0
        - 200.0
        cog_kp:
        - 0.0
        - 200.0
        cog_kd:
        - 0.0
        - 30.0
        cog_ref_deg:
        - -40.0
        - 40.0
        kappa_ramp:
        - 0.0
        - 0.2
  B:
    feasible: true
    limits:
      mu: 0.6
      torque_limit: 6.0
      cond_limit: 200.0
      rate_hz: 1000.0
      duration: 3.0
    normal_force_margin: 2.0
    crest_rate_min: 0.3
    objective: actuator energy, J (int sum |tau_i omega_i| dt)
    params:
      strategy: switching
      kappa: 0.3203825857024063
      kappa_phi_g:
      - 1.3617314377149026
      - 1.4662638822548995
      - 1.5707963267948966
      kappa_values:
      - 0.9249779811660941
      - 0.9684706927324074
      - 0.3203825857024063
      kp: 200.0
      kd: 28.284271247461902
      theta_ref:
      - 5.026548245743669
      - 1.8849257329657947
      - 1.2566370614359172
      - 1.2566806812558498
      switch_phi_g: 1.1809176995548052
      switch_delay: 0.0
      cog_joint: 2
      cog_kp: 97.2045664502773
      cog_kd: 6.9746809593004
      cog_ref: 1.4530796877285188
      kappa_ramp: 0.0121598202382531
    vector:
      kappa_0: 0.924978
      kappa_1: 0.968471
      kappa_2: 0.320383
      switch_phi_g_deg: 67.6616
      switch_delay: 0.0
      ref_a_deg: -0.001711
      ref_b_deg: 0.002499
      shape_kp: 200.0
      cog_kp: 97.204566
      cog_kd: 6.974681
      cog_ref_deg: -24.744667
      kappa_ramp: 0.01216
    result:
      end: landed
      t_end: 0.765
      passed_90deg: true
      max_phi_g_deg: 130.061
      peak_torque_commanded: 4.5099
      min_normal_force: 32.8897
      friction_used: 0.2032
      max_cond: 13.29
      energy: 0.0015
      saturated_steps: 0
      singular_steps: 0
      margins:
        goal: 1.0
        crest_rate: 1.0
        torque: 0.24836
        normal_force: 0.55632
        friction: 0.26248
        cond: 0.93355
      binding: torque
    search:
      method: 'scipy.optimize: differential_evolution, then Nelder-Mead polish'
      seed: 12
      warm_start: true
      evaluations: 600
      seconds: 105.3
      cog_joints:
      - 2
      - 1
      - 3
      - 4
      region:
        kappa_0:
        - -1.5
        - 1.5
        kappa_1:
        - -1.5
        - 1.5
        kappa_2:
        - -1.5
        - 1.5
        switch_phi_g_deg:
        - 60.0
        - 120.0
        switch_delay:
        - 0.0
        - 0.3
        ref_a_deg:
        - -60.0
        - 60.0
        ref_b_deg:
        - -60.0
        - 60.0
        shape_kp:
        - 5.0
        - 200.0
        cog_kp:
        - 0.0
        - 200.0
        cog_kd:
        - 0.0
        - 30.0
        cog_ref_deg:
        - -40.0
        - 40.0
        kappa_ramp:
        - 0.0
        - 0.2
  C:
    feasible: true
    limits:
      mu: 0.6
      torque_limit: 6.0
      cond_limit: 200.0
      rate_hz: 1000.0
      duration: 3.0
    normal_force_margin: 2.0
    crest_rate_min: 0.3
    objective: actuator energy, J (int sum |tau_i omega_i| dt)
    params:
      strategy: switching
      kappa: -0.833887487412571
      kappa_phi_g:
      - 1.3075329306157137
      - 1.439164628705305
      - 1.5707963267948966
      kappa_values:
      - 0.43934552496499346
      - -0.820379777701354
      - -0.833887487412571
      kp: 195.7170687915065
      kd: 27.979783329504645
      theta_ref:
      - 5.0324266360086325
      - 1.8849555921538759
      - 1.6329115945385266
      - 1.2566370614359172
      switch_phi_g: 1.1135428327260468
      switch_delay: 0.06107222790377807
      cog_joint: 1
      cog_kp: 49.710663220204125
      cog_kd: 15.47550776791137
      cog_ref: 5.042379196232393
      kappa_ramp: 2.1558040876348837e-06
    vector:
      kappa_0: 0.439346
      kappa_1: -0.82038
      kappa_2: -0.833887
      switch_phi_g_deg: 63.801305
      switch_delay: 0.061072
      ref_a_deg: 0.336807
      ref_b_deg: 21.558943
      shape_kp: 195.717069
      cog_kp: 49.710663
      cog_kd: 15.475508
      cog_ref_deg: 0.907047
      kappa_ramp: 2.0e-06
    result:
      end: landed
      t_end: 1.03
      passed_90deg: true
      max_phi_g_deg: 125.472
      peak_torque_commanded: 5.9759
      min_normal_force: 28.5942
      friction_used: 0.1811
      max_cond: 104.02
      energy: 1.2215
      saturated_steps: 0
      singular_steps: 0
      margins:
        goal: 1.0
        crest_rate: 0.04136
        torque: 0.00401
        normal_force: 0.47896
        friction: 0.23533
        cond: 0.4799
      binding: torque
    search:
      method: 'scipy.optimize: differential_evolution, then Nelder-Mead polish'
      seed: 12
      warm_start: true
      evaluations: 600
      seconds: 135.7
      cog_joints:
      - 2
      - 1
      - 3
      - 4
      region:
        kappa_0:
        - -1.5
        - 1.5
        kappa_1:
        - -1.5
        - 1.5
        kappa_2:
        - -1.5
        - 1.5
        switch_phi_g_deg:
        - 60.0
        - 120.0
        switch_delay:
        - 0.0
        - 0.3
        ref_a_deg:
        - -60.0
        - 60.0
        ref_b_deg:
        - -60.0
        - 60.0
        shape_kp:
        - 5.0
        - 200.0
        cog_kp:
        - 0.0
        - 200.0
        cog_kd:
        - 0.0
        - 30.0
        cog_ref_deg:
        - -40.0
        - 40.0
        kappa_ramp:
        - 0.0
        - 0.2
  D:
    feasible: true
    limits:
      mu: 0.6
      torque_limit: 6.0
      cond_limit: 200.0
      rate_hz: 1000.0
      duration: 3.0
    normal_force_margin: 2.0
    crest_rate_min: 0.3
    objective: actuator energy, J (int sum |tau_i omega_i| dt)
    params:
      strategy: switching
      kappa: -0.17552057134777183
      kappa_phi_g:
      - 1.2288006316201352
      - 1.399798479207516
      - 1.5707963267948966
      kappa_values:
      - 0.34479829002387397
      - -0.9203416187430514
      - -0.17552057134777183
      kp: 12.098100284956733
      kd: 6.956464701256445
      theta_ref:
      - 5.026548245743669
      - 2.5023274728245393
      - 1.2566370614359172
      - 0.534864805408566
      switch_phi_g: 1.047603766438158
      switch_delay: 0.1392758339410819
      cog_joint: 1
      cog_kp: 106.11276700729573
      cog_kd: 0.016254066380882948
      cog_ref: 5.078907160731133
      kappa_ramp: 0.0
    vector:
      kappa_0: 0.344798
      kappa_1: -0.920342
      kappa_2: -0.175521
      switch_phi_g_deg: 60.023274
      switch_delay: 0.139276
      ref_a_deg: 35.372803
      ref_b_deg: -41.354504
      shape_kp: 12.0981
      cog_kp: 106.112767
      cog_kd: 0.016254
      cog_ref_deg: 2.999945
      kappa_ramp: 0.0
    result:
      end: landed
      t_end: 1.073
      passed_90deg: true
      max_phi_g_deg: 117.69
      peak_torque_commanded: 5.9422
      min_normal_force: 17.3989
      friction_used: 0.5819
      max_cond: 110.46
      energy: 7.3862
      saturated_steps: 0
      singular_steps: 0
      margins:
        goal: 1.0
        crest_rate: 0.0009
        torque: 0.00963
        normal_force: 0.27733
        friction: 0.00567
        cond: 0.44772
      binding: crest_rate
    search:
      method: 'scipy.optimize: differential_evolution, then Nelder-Mead polish'
      seed: 12
      warm_start: true
      evaluations: 1200
      seconds: 219.9
      cog_joints:
      - 2
      - 1
      - 3
      - 4
      region:
        kappa_0:
        - -1.5
        - 1.5
        kappa_1:
        - -1.5
        - 1.5
        kappa_2:
        - -1.5
        - 1.5
        switch_phi_g_deg:
        - 60.0
        - 120.0
        switch_delay:
        - 0.0
        - 0.3
        ref_a_deg:
        - -60.0
        - 60.0
        ref_b_deg:
        - -60.0
        - 60.0
        shape_kp:
        - 5.0
        - 200.0
        cog_kp:
        - 0.0
        - 200.0
        cog_kd:
        - 0.0
        - 30.0
        cog_ref_deg:
        - -40.0
        - 40.0
        kappa_ramp:
        - 0.0
        - 0.2
  E:
    feasible: false
    limits:
      mu: 0.6
      torque_limit: 6.0
      cond_limit: 200.0
      rate_hz: 1000.0
      duration: 3.0
    normal_force_margin: 2.0
    crest_rate_min: 0.3
    objective: actuator energy, J (int sum |tau_i omega_i| dt)
    params:
      strategy: switching
      kappa: -0.09162706594343578
      kappa_phi_g:
      - 1.2415717135739541
      - 1.4061840201844253
      - 1.5707963267948966
      kappa_values:
      - 0.4157286757116776
      - -0.5673645659434361
      - -0.09162706594343578
      kp: 16.559414818112607
      kd: 8.138652177876287
      theta_ref:
      - 5.0876923416528195
      - 1.8849555921538759
      - 2.085652762209456
      - 1.2566370614359172
      switch_phi_g: 1.2649215224733907
      switch_delay: 0.04654274056677185
      cog_joint: 2
      cog_kp: 123.72976572956236
      cog_kd: 14.032605659434353
      cog_ref: 1.8628754596397985
      kappa_ramp: 0.0
    vector:
      kappa_0: 0.415729
      kappa_1: -0.567365
      kappa_2: -0.091627
      switch_phi_g_deg: 72.474665
      switch_delay: 0.046543
      ref_a_deg: 3.503299
      ref_b_deg: 47.499101
      shape_kp: 16.559415
      cog_kp: 123.729766
      cog_kd: 14.032606
      cog_ref_deg: -1.265098
      kappa_ramp: 0.0
    result:
      end: fell_back
      t_end: 0.579
      passed_90deg: false
      max_phi_g_deg: 80.362
      peak_torque_commanded: 5.977
      min_normal_force: 37.3885
      friction_used: 0.2165
      max_cond: 156.88
      energy: 10.4689
      saturated_steps: 0
      singular_steps: 0
      margins:
        goal: -0.96379
        crest_rate: -1.0
        torque: 0.00383
        normal_force: 0.63735
        friction: 0.32325
        cond: 0.21562
      binding: torque
    search:
      method: 'scipy.optimize: differential_evolution, then Nelder-Mead polish'
      seed: 12
      warm_start: true
      evaluations: 1200
      seconds: 145.2
      cog_joints:
      - 2
      - 1
      - 3
      - 4
      region:
        kappa_0:
        - -1.5
        - 1.5
        kappa_1:
        - -1.5
        - 1.5
        kappa_2:
        - -1.5
        - 1.5
        switch_phi_g_deg:
        - 60.0
        - 120.0
        switch_delay:
        - 0.0
        - 0.3
        ref_a_deg:
        - -60.0
        - 60.0
        ref_b_deg:
        - -60.0
        - 60.0
        shape_kp:
        - 5.0
        - 200.0
        cog_kp:
        - 0.0
        - 200.0
        cog_kd:
        - 0.0
        - 30.0
        cog_ref_deg:
        - -40.0
        - 40.0
        kappa_ramp:
        - 0.0
        - 0.2
    evidence:
      goal_reached: false
      best_max_phi_g_deg: 80.362
      best_violation: 1.96379
      best_margins:
        goal: -0.96379
        crest_rate: -1.0
        torque: 0.00383
        normal_force: 0.63735
        friction: 0.32325
        cond: 0.21562
      binding: torque
