<?xml version="1.0"?>
<!--
  tandem MAVLink dialect: two quadrotors carrying one cable-suspended payload.

  Id block reserved for this dialect (collides with nothing in pymavlink's all.xml,
  checked by tests/test_messages_dialect.py):
    messages: 52500 - 52519
    MAV_CMD:  52500 - 52519

  Frames: the custom TANDEM_* messages carry the INTERNAL world frame (x, y, z up,
  gravity along -z; the paper's frame) and the body frame FLU (z = thrust axis).
  Standard MAVLink messages (MISSION_ITEM_INT, SET_POSITION_TARGET_LOCAL_NED, ...)
  stay NED/FRD; messages/frames.py is the one place that converts.
  Quaternions are scalar-first (w, x, y, z) on the wire.
  Times are uint64 microseconds of SIMULATION time (the simulator owns the clock).
-->
<mavlink>
  <include>common.xml</include>
  <enums>
    <enum name="TANDEM_SIM_STATUS">
      <description>State of the simulator's physics.</description>
      <entry value="0" name="TANDEM_SIM_STATUS_WAITING">
        <description>Held at trim; physics not started (waiting for the first command).</description>
      </entry>
      <entry value="1" name="TANDEM_SIM_STATUS_RUNNING">
        <description>Physics running.</description>
      </entry>
      <entry value="2" name="TANDEM_SIM_STATUS_PAUSED">
        <description>Lockstep paused: the rotor command for the current tick did not arrive in time.</description>
      </entry>
      <entry value="3" name="TANDEM_SIM_STATUS_DIVERGED">
        <description>Flight ended by the simulator (tilt, cable angle, NaN or geofence limit); see STATUSTEXT for when and why.</description>
      </entry>
    </enum>
    <enum name="TANDEM_CONTROLLER">
      <description>Control law selected in the flight controller.</description>
      <entry value="0" name="TANDEM_CONTROLLER_MPC">
        <description>Constrained linear MPC (the paper's controller).</description>
      </entry>
      <entry value="1" name="TANDEM_CONTROLLER_LQR">
        <description>Infinite-horizon LQR with rotor-speed clipping (the paper's baseline).</description>
      </entry>
    </enum>
    <enum name="TANDEM_MODE">
      <description>Flight controller mode; sent as custom_mode of MAV_CMD_DO_SET_MODE (base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and of HEARTBEAT.</description>
      <entry value="0" name="TANDEM_MODE_STANDBY">
        <description>Disarmed or idle at trim; no reference tracked.</description>
      </entry>
      <entry value="1" name="TANDEM_MODE_HOLD">
        <description>Hold the payload at its current reference position.</description>
      </entry>
      <entry value="2" name="TANDEM_MODE_MISSION">
        <description>Fly the uploaded mission of timed payload waypoints.</description>
      </entry>
      <entry value="3" name="TANDEM_MODE_GOTO">
        <description>Go to a payload position set by SET_POSITION_TARGET_LOCAL_NED.</description>
      </entry>
    </enum>
    <enum name="TANDEM_QP_STATUS">
      <description>Outcome of the controller's optimisation in one tick.</description>
      <entry value="0" name="TANDEM_QP_STATUS_SOLVED">
        <description>QP solved; its first input was applied.</description>
      </entry>
      <entry value="1" name="TANDEM_QP_STATUS_FALLBACK_SHIFTED">
        <description>QP failed or was late; the previous plan shifted by one tick was applied.</description>
      </entry>
      <entry value="2" name="TANDEM_QP_STATUS_FALLBACK_TRIM">
        <description>QP failed and no previous plan was usable; trim rotor speeds were applied.</description>
      </entry>
      <entry value="3" name="TANDEM_QP_STATUS_NOT_RUN">
        <description>No QP this tick (LQR selected, standby, or no state yet).</description>
      </entry>
      <entry value="4" name="TANDEM_QP_STATUS_INFEASIBLE">
        <description>Solver reported primal or dual infeasibility (a fallback was applied).</description>
      </entry>
      <entry value="5" name="TANDEM_QP_STATUS_MAX_ITER">
        <description>Solver hit its iteration limit (a fallback was applied).</description>
      </entry>
      <entry value="6" name="TANDEM_QP_STATUS_SOLVED_BY_PIQP">
        <description>The configured real-time solver (DAQP, condensed QP) did not report success; piqp's answer on the sparse QP was applied instead.</description>
      </entry>
    </enum>
    <enum name="TANDEM_FAILSAFE" bitmask="true">
      <description>Active failsafe conditions in the flight controller (bitmask).</description>
      <entry value="1" name="TANDEM_FAILSAFE_STATE_LOST">
        <description>No simulator state received within the state timeout.</description>
      </entry>
      <entry value="2" name="TANDEM_FAILSAFE_GCS_LOST">
        <description>No ground-station heartbeat within the GCS timeout.</description>
      </entry>
      <entry value="4" name="TANDEM_FAILSAFE_ESTIMATOR">
        <description>Estimator rejected the state (NaN, slack cable or out-of-model configuration).</description>
      </entry>
      <entry value="8" name="TANDEM_FAILSAFE_DEADLINE">
        <description>Real time: the last command answered a state the controller had received longer ago than fc.toml realtime_max_state_age_s (a starved or stalled controller); a running mission fell back to HOLD.</description>
      </entry>
      <entry value="16" name="TANDEM_FAILSAFE_BOUNDS">
        <description>A hard envelope bound (cable angle, x_P lower bound) is violated by the measured state.</description>
      </entry>
    </enum>
    <enum name="TANDEM_ESTIMATOR_FLAGS" bitmask="true">
      <description>What the flight controller's state estimator (flight/ekf.py) fused and noticed since its previous TANDEM_ESTIMATE (bitmask).</description>
      <entry value="1" name="TANDEM_ESTIMATOR_MOCAP_QUAD1">
        <description>A motion-capture pose of quad 1 was fused.</description>
      </entry>
      <entry value="2" name="TANDEM_ESTIMATOR_MOCAP_QUAD2">
        <description>A motion-capture pose of quad 2 was fused.</description>
      </entry>
      <entry value="4" name="TANDEM_ESTIMATOR_MOCAP_PAYLOAD">
        <description>A motion-capture position of the payload marker was fused.</description>
      </entry>
      <entry value="8" name="TANDEM_ESTIMATOR_MOCAP_LOST">
        <description>No motion-capture sample was fused for longer than controller.toml [estimator] mocap_timeout_s: the estimate runs on the IMU and the model alone.</description>
      </entry>
      <entry value="16" name="TANDEM_ESTIMATOR_REJECTED">
        <description>A motion-capture sample failed the innovation gate and was not fused (an outlier).</description>
      </entry>
      <entry value="32" name="TANDEM_ESTIMATOR_IMU_GAP">
        <description>An IMU sample expected in the step did not arrive (the prediction ran on the model alone).</description>
      </entry>
      <entry value="64" name="TANDEM_ESTIMATOR_RESET">
        <description>A body failed its innovation gate for controller.toml [estimator] gate_reset_s: the estimate, not the sensor, was off; the covariance was reset to the first estimate's and the frame fused.</description>
      </entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="52500" name="MAV_CMD_TANDEM_TIMED_WAYPOINT" hasLocation="true" isDestination="true">
        <description>Timed payload waypoint, sent as a MISSION_ITEM_INT with frame MAV_FRAME_LOCAL_NED: x, y = north, east position in m * 1e4 (0.1 mm resolution), z = down position in m (float). The internal z-up frame maps as north = x, east = -y, down = -z (messages/frames.py).</description>
        <param index="1" label="Time" units="s" minValue="0">Time from mission start.</param>
        <param index="2" label="Velocity north" units="m/s">Payload velocity, north (same frame as the position).</param>
        <param index="3" label="Velocity east" units="m/s">Payload velocity, east (same frame as the position).</param>
        <param index="4" label="Velocity down" units="m/s">Payload velocity, down (same frame as the position).</param>
        <param index="5" label="North" units="m">Payload position north, m * 1e4 in MISSION_ITEM_INT.x.</param>
        <param index="6" label="East" units="m">Payload position east, m * 1e4 in MISSION_ITEM_INT.y.</param>
        <param index="7" label="Down" units="m">Payload position down, m, in MISSION_ITEM_INT.z.</param>
      </entry>
      <entry value="52501" name="MAV_CMD_TANDEM_SET_CONTROLLER" hasLocation="false" isDestination="false">
        <description>Select the control law (accepted in any mode; switching takes effect at the next tick).</description>
        <param index="1" label="Controller" enum="TANDEM_CONTROLLER">Control law to use.</param>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="52550" name="MAV_CMD_TANDEM_RESET" hasLocation="false" isDestination="false">
        <description>Park the vehicle at once at the simulator's initial pose, at rest and disarmed (simulator WAITING, as before the first arm), from any state; clears a diverged simulator. Sent to the simulator (it parks and answers) and to the flight controller (it disarms, clears its mission and failsafes, and answers).</description>
        <param index="1" reserved="true" default="0"/>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="52551" name="MAV_CMD_TANDEM_SET_PACE" hasLocation="false" isDestination="false">
        <description>Sent to a lockstep simulator (tandem-mavlink sends it while a UDP client is connected, as PX4 SITL runs at the wall clock): step at most Pace x the wall clock, in a mission and in the idle, until the lease lapses (renewed by repeating the command, lifted at once with Pace 0). timing.toml's slower paces still apply. A real-time simulator accepts it and changes nothing.</description>
        <param index="1" label="Pace" minValue="0">Fastest pace, k x wall clock (dimensionless): 0 lifts the cap, otherwise at least 1 (a slower pace would stretch the gaps the flight controller's state timeout allows).</param>
        <param index="2" label="Lease" units="s" minValue="0" maxValue="60">How long the cap holds after this command, in (0, 60] s.</param>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="52552" name="MAV_CMD_TANDEM_LOAD_CASE" hasLocation="false" isDestination="false">
        <description>Warm stacks (docs/campaigns.md): re-read the node's own config files from its config directory (the campaign case's, written there by the ground), then start over as a freshly started node would: the simulator builds the case's plant, disturbances, sensor models and seeds and parks at the initial pose (WAITING); the flight controller rebuilds its control laws, estimator, inner loop and mission server from the case's controller.toml (its preset already merged), disarmed, every counter and failsafe cleared. Answered (COMMAND_ACK) once the node is rebuilt: ACCEPTED, or FAILED with a STATUSTEXT naming the config error (the node then keeps its previous case's config, parked). The vehicle, timing and bus files stay those of the node's start: a case that changes them needs a fresh stack. Ground stations only.</description>
        <param index="1" reserved="true" default="0"/>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
      <entry value="52553" name="MAV_CMD_TANDEM_SET_GEOFENCE" hasLocation="false" isDestination="false">
        <description>Sent to the flight controller (tandem-mavlink sends it when a client sets GF_ACTION, GF_MAX_HOR_DIST or GF_MAX_VER_DIST): the parameters of the uploaded geofence (mission_type FENCE), as PX4's. Answered ACCEPTED, or DENIED with a STATUSTEXT naming the bad value.</description>
        <param index="1" label="Action" minValue="0" maxValue="5" increment="1">GF_ACTION on a breach: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land.</param>
        <param index="2" label="Max horizontal distance" units="m" minValue="0">GF_MAX_HOR_DIST from home (0: off).</param>
        <param index="3" label="Max vertical distance" units="m" minValue="0">GF_MAX_VER_DIST above home (0: off).</param>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" reserved="true" default="0"/>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="52500" name="TANDEM_SIM_STATE">
      <description>Simulator truth state, published every lockstep tick (or at the real-time state rate). Positions, velocities and attitudes are in the INTERNAL world frame (x, y, z up; gravity along -z), not NED; body rates in the body frame FLU (z = thrust axis). Arrays hold quad 1 then quad 2. Payload: 182 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of this state.</field>
      <field type="uint32_t" name="tick">Lockstep tick index (0 at physics start); the command answering this state carries the same time_usec.</field>
      <field type="float[6]" name="quad_pos" units="m">Quad centre-of-mass positions, world z-up frame: quad 1 x, y, z then quad 2 x, y, z.</field>
      <field type="float[6]" name="quad_vel" units="m/s">Quad centre-of-mass velocities, world z-up frame: quad 1 x, y, z then quad 2 x, y, z.</field>
      <field type="float[8]" name="quad_q">Quad attitude quaternions body(FLU)->world(z-up), scalar-first: quad 1 w, x, y, z then quad 2 w, x, y, z (unit norm, dimensionless).</field>
      <field type="float[6]" name="quad_rates" units="rad/s">Quad angular velocities in their body frames (FLU, z = thrust axis): quad 1 p, q, r then quad 2 p, q, r.</field>
      <field type="float[3]" name="payload_pos" units="m">Payload position, world z-up frame: x, y, z.</field>
      <field type="float[3]" name="payload_vel" units="m/s">Payload velocity, world z-up frame: x, y, z.</field>
      <field type="float[2]" name="cable_tension" units="N">Cable tensions (0 when slack): cable 1 (quad 1), cable 2 (quad 2).</field>
      <field type="uint8_t" name="cable_taut" display="bitmask">Taut cables, bitmask: bit 0 = cable 1, bit 1 = cable 2 (set = taut).</field>
      <field type="uint8_t" name="sim_status" enum="TANDEM_SIM_STATUS">Simulator status.</field>
      <field type="float[8]" name="rotor_speed" units="rad/s">Actual rotor speeds: quad 1 rotors 1-4 then quad 2 rotors 1-4 (numbering of common/vehicle.py).</field>
    </message>
    <message id="52501" name="TANDEM_CONTROLLER_STATUS">
      <description>Flight controller status, published once per control tick. Positions in the INTERNAL world frame (z up). The predicted payload path holds at most 16 points (horizon N &lt;= 15; N = 10 by default): points 0..horizon_len are used (point 0 = the current estimate), the rest are zero. Payload: 247 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of the state this tick answers.</field>
      <field type="uint32_t" name="tick">Control tick index.</field>
      <field type="uint8_t" name="controller" enum="TANDEM_CONTROLLER">Control law in use.</field>
      <field type="uint8_t" name="mode" enum="TANDEM_MODE">Flight controller mode.</field>
      <field type="uint8_t" name="qp_status" enum="TANDEM_QP_STATUS">Outcome of this tick's optimisation.</field>
      <field type="uint8_t" name="failsafe" enum="TANDEM_FAILSAFE" display="bitmask">Active failsafes (bitmask, 0 = none).</field>
      <field type="float" name="solve_time" units="s">Wall-clock QP solve time (0 when not run).</field>
      <field type="uint16_t" name="iterations">Solver iterations (count; 0 when not run).</field>
      <field type="float" name="cost">Optimal QP objective value (dimensionless; NaN when not run).</field>
      <field type="float" name="max_slack">Largest soft-constraint slack in the solution, in the constrained quantity's SI unit (rad or rad/s; 0 when all soft bounds hold).</field>
      <field type="float" name="deadline_slack" units="s">Wall-clock time left to the tick's deadline when the command was published (negative = late).</field>
      <field type="uint32_t" name="missed_deadlines">Missed deadlines since start (count).</field>
      <field type="float" name="latency" units="s">Wall-clock time from receipt of the state to publication of the command.</field>
      <field type="float[3]" name="ref_pos" units="m">Payload reference position now, world z-up frame: x, y, z.</field>
      <field type="uint8_t" name="horizon_len">Prediction horizon N used (count of steps); pred_* points 0..N are valid (N &lt;= 15).</field>
      <field type="float[16]" name="pred_x" units="m">Predicted payload x over the horizon, world z-up frame (point k at k controller periods ahead).</field>
      <field type="float[16]" name="pred_y" units="m">Predicted payload y over the horizon, world z-up frame.</field>
      <field type="float[16]" name="pred_z" units="m">Predicted payload z over the horizon, world z-up frame (up).</field>
    </message>
    <message id="52520" name="TANDEM_TRUTH_SAMPLES">
      <description>Simulator truth between controller ticks, for metrics (RMSE, bound violations) that do not depend on the 5 Hz tick sampling: up to 8 samples at a fixed period, payload position and cable angles, INTERNAL world frame (z up). Published in both clocks; a tick's samples may span several messages (consecutive time_usec). Payload: 237 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of sample 0.</field>
      <field type="uint32_t" name="period_us" units="us">Time between consecutive samples.</field>
      <field type="uint8_t" name="count">Samples used (0..8); entries past count are zero.</field>
      <field type="float[24]" name="payload_pos" units="m">Payload position of each sample, world z-up frame: sample 0 x, y, z, then sample 1, ...</field>
      <field type="float[32]" name="cable_angles" units="rad">Cable angles of each sample (paper eq. 1, from the cable vectors): sample 0 alpha1, beta1, alpha2, beta2, then sample 1, ...</field>
    </message>
    <message id="52521" name="TANDEM_PLANT">
      <description>The vehicle and disturbances the simulator integrates (vehicle.toml scaled by sim.toml [plant], and sim.toml's physics and disturbances), which may differ from the flight controller's model. Published once at start and on MAV_CMD_REQUEST_MESSAGE (param1 = 52521). World frame z up.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of the announcement.</field>
      <field type="float[2]" name="quad_mass" units="kg">Mass of quad 1, quad 2.</field>
      <field type="float" name="payload_mass" units="kg">Payload mass.</field>
      <field type="float[3]" name="inertia" units="kg m^2">Quad inertia about body x, y, z (both quads).</field>
      <field type="float" name="cable_length" units="m">Cable length (both cables).</field>
      <field type="float" name="thrust_coefficient" units="N/(rad/s)^2">k_F: rotor thrust = k_F w^2.</field>
      <field type="float" name="horizontal_coefficient" units="N/(rad/s)^2">k_M: in-plane rotor force k_M w^2 (yaw moment).</field>
      <field type="float" name="arm_length" units="m">Hub to rotor centre.</field>
      <field type="float" name="gravity" units="m/s^2">Gravitational acceleration, along -z.</field>
      <field type="float" name="motor_time_constant" units="s">First-order rotor-speed lag (0 = none).</field>
      <field type="float[3]" name="wind_payload" units="N">Constant wind force on the payload, world frame.</field>
      <field type="float[3]" name="wind_quad" units="N">Constant wind force on each quad, world frame.</field>
      <field type="float" name="gust_std" units="N">Stationary standard deviation of the Gauss-Markov gust force per axis and body (0 = off).</field>
      <field type="float" name="gust_time_constant" units="s">Gust correlation time.</field>
      <field type="uint32_t" name="gust_seed">Seed of the gust sequence (dimensionless).</field>
      <field type="uint16_t" name="physics_rate" units="Hz">Fixed RK4 step rate.</field>
    </message>
    <message id="52522" name="TANDEM_MOCAP">
      <description>One motion-capture frame from the simulator's sensor models: the pose of every tracked body at one capture instant, with the noise, latency and dropouts of sim.toml [sensors.mocap]. One frame holds all three bodies because MAVLink's mocap messages (ATT_POS_MOCAP, ODOMETRY) carry no body id. INTERNAL world frame (z up). Payload: 77 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of the capture (the frame is delivered its latency later).</field>
      <field type="float[9]" name="pos" units="m">Measured positions, world z-up frame: quad 1 x, y, z, quad 2 x, y, z, payload marker x, y, z (NaN where not visible).</field>
      <field type="float[8]" name="q">Measured attitudes body(FLU)->world(z-up), scalar-first: quad 1 w, x, y, z then quad 2 w, x, y, z (NaN where not visible; dimensionless).</field>
      <field type="uint8_t" name="visible" display="bitmask">Bodies seen in this frame, bitmask: bit 0 = quad 1, bit 1 = quad 2, bit 2 = payload marker.</field>
    </message>
    <message id="52523" name="TANDEM_SENSOR_TICK">
      <description>The end of one batch of sensor frames (HIGHRES_IMU per quad with id = quad index 0/1, TANDEM_MOCAP): published after them, every lockstep step or at the real-time state rate. The flight controller answers it (HIL_ACTUATOR_CONTROLS carries its time_usec) when it flies on sensors. Holds no vehicle state. Payload: 15 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time now: the instant the command answering this tick refers to.</field>
      <field type="uint32_t" name="tick">Step index (0 at physics start), as TANDEM_SIM_STATE's.</field>
      <field type="uint8_t" name="sim_status" enum="TANDEM_SIM_STATUS">Simulator status.</field>
      <field type="uint8_t" name="imu_count">HIGHRES_IMU frames published since the previous tick, both quads (count).</field>
      <field type="uint8_t" name="mocap_count">TANDEM_MOCAP frames published since the previous tick (count).</field>
    </message>
    <message id="52524" name="TANDEM_ESTIMATE">
      <description>The flight controller's state estimate (flight/ekf.py) in the paper's 26-state order (docs/estimation.md), its standard deviations, the estimated gyro biases and what the estimator fused. INTERNAL world frame (z up). Payload: 246 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time the estimate refers to.</field>
      <field type="float[26]" name="x">State estimate in SI units: payload x, dx, y, dy, z, dz (m, m/s), then per quad alpha, dalpha, beta, dbeta, phi, dphi, theta, dtheta, psi, dpsi (rad, rad/s).</field>
      <field type="float[26]" name="std">Standard deviation of each entry of x (square root of the covariance diagonal), in its SI unit.</field>
      <field type="float[6]" name="gyro_bias" units="rad/s">Estimated gyro biases, body FLU: quad 1 p, q, r then quad 2 p, q, r.</field>
      <field type="uint16_t" name="flags" enum="TANDEM_ESTIMATOR_FLAGS" display="bitmask">What was fused and noticed since the previous estimate.</field>
      <field type="float" name="innovation_ratio">Largest motion-capture innovation test ratio since the previous estimate (normalised innovation squared over its gate; above 1 = rejected; 0 when none; dimensionless).</field>
    </message>
    <message id="52525" name="TANDEM_IMU_BIAS">
      <description>The IMU biases the flight controller's state estimator (flight/ekf.py) estimates, with their standard deviations, body FLU, quad 1 x, y, z then quad 2 x, y, z (TANDEM_ESTIMATE carries the gyro biases, and has no room left for the accelerometer's). Sent with ESTIMATOR_STATUS. Payload: 104 bytes.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time the estimate refers to.</field>
      <field type="float[6]" name="accel_bias" units="m/s/s">Estimated accelerometer biases.</field>
      <field type="float[6]" name="accel_bias_std" units="m/s/s">Standard deviation of each accelerometer bias.</field>
      <field type="float[6]" name="gyro_bias" units="rad/s">Estimated gyro biases (as in TANDEM_ESTIMATE).</field>
      <field type="float[6]" name="gyro_bias_std" units="rad/s">Standard deviation of each gyro bias.</field>
    </message>
    <message id="52550" name="TANDEM_BUS_DROPS">
      <description>Cumulative count of frames a node dropped on one key for one reason (messages/bus.py DROP_REASONS, or the recorder's own: backlog_full, stop_deadline). Sent when the count changes, at most once per second per node; the sender is the node that dropped.</description>
      <field type="uint64_t" name="time_usec" units="us">Wall-clock time of the count (Unix epoch).</field>
      <field type="uint32_t" name="count">Frames dropped since the node started (count).</field>
      <field type="char[16]" name="reason">Why (text, dimensionless): a DROP_REASONS name (e.g. decode, queue_full) or the recorder's own reason.</field>
      <field type="char[64]" name="key">Zenoh key (text, dimensionless) of the dropped frames (truncated to 64 bytes), or the node's own queue name.</field>
    </message>
  </messages>
</mavlink>
