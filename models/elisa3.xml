<!--
  GCtronic Elisa-3, differential drive, for MuJoCo (>= 3.1).

  Frame: x forward, y left, z up; the model's origin is the midpoint between the wheel contact points on
  the floor. Sources (the project's Elisa-3 reference notes): GCtronic URDF and the Webots PROTO for
  geometry, total mass (39 g) and centre-of-mass height (15 mm); the firmware for the speed loop and
  odometry constants.

  Inertia: the Webots PROTO's diag(4.37e-5, 4.89e-5, 4.32e-5) kg m^2 cannot be right: its vertical-axis value
  exceeds what 39 g can have inside the 27 mm bounding radius even with all of it on the rim
  (m r^2 = 2.84e-5), and its x/y values are swapped relative to this frame. Instead the chassis carries its
  mass in parts whose sizes follow the robot's published dimensions (50 mm diameter, 30 mm tall, wheels at
  y = +-20 mm, r = 4.5 mm) and whose masses are estimates that add up to the published total and put the
  centre of mass at the published 15 mm (the battery height is solved for that):
    main PCB with MCU, IR sensors, motor drivers   12 g  disc r 25 mm, 1.6 mm thick, z 6 mm
    top PCB with RGB LED, diffuser                  6 g  disc r 24 mm, 1.6 mm thick, z 31 mm
    LiPo battery                                   9 g  box 24 x 16 x 6 mm, z 21.8 mm (solved: COM 15.0 mm)
    two DC gear motors                        2 x 3 g  cylinders r 3.5 mm, 12 mm long along y, y +-12 mm, z 4.5
    four spacers / screws                     4 x 1 g  cylinders r 1.5 mm at radius 20 mm, z 7..30 mm
    wheels (their own bodies)                 2 x 1 g  spheres r 4.5 mm at y +-20 mm
  MuJoCo composes the body inertia (solid parts, parallel-axis theorem); tests recompute it in closed
  form and check the physical bounds (I_zz <= m r^2 for r = 25 mm, triangle inequalities). Result:
  I_zz ~ 8.7e-6 kg m^2 for the chassis, ~ 0.75 of a uniform 37 g disc of r = 25 mm (the battery and motors
  sit near the axis). The individual masses are not measured: treat them as a plausible distribution,
  not as data.
  Every physical constant the Python side needs is read from the compiled model, never duplicated:
    wheel radius        geom_size of `wheel_left_contact` / `wheel_right_contact`
    wheel positions     body_pos of `wheel_left` / `wheel_right` (y = +-20 mm)
    wheel speed limit   actuator_ctrlrange of `left_p` / `right_p` [rad/s] (133.33 rad/s = 0.6 m/s)
    firmware constants  custom numerics (`firmware_wheel_distance`)

  Speed loop: the firmware runs a PID (P=15, I=2, D=3, in ADC/PWM units) on the back-EMF speed. Its
  gains do not carry over unit for unit, so the loop is a MuJoCo `velocity` actuator per wheel (a
  proportional speed servo, evaluated inside mj_step at every physics step) whose gain sets the same
  kind of response: with the wheel's reflected inertia J ~ 9e-7 kg m^2 (armature 5e-7 for the geared
  rotor, plus the wheel's share of the robot's mass) kv = 9e-5 N m s/rad gives a 10 ms speed time
  constant. The torque limit (joint actuatorfrcrange, 5e-4 N m, the motor's stall torque at the
  gearbox) bounds the acceleration to ~2.5 m/s^2, below the wheels' friction limit. The firmware's I
  term removes the steady-state error under load; here the only load is the sliders' drag (they carry
  ~1 % of the weight), so the P-only error is < 0.1 % of the set-point (tested), and a P servo cannot
  wind up when a robot is blocked. The D term is left out: on an ADC speed it mostly amplifies noise.

  Contacts: wheels are spheres (one contact point each, exactly at y = +-20 mm) with rubber-like friction
  1.0 and stiff contacts (solref time constant 3 ms: with MuJoCo's default 20 ms the wheels sink
  0.25 mm into the floor and roll on a 3 % smaller effective radius; at 3 ms they sink 12 um and the
  rolling speed is within 0.2 % of omega * r). MuJoCo scales a contact's stiffness with the effective mass
  at the contact, which depends on the inertia: with the Webots inertia 4 ms gave the same 11 um; with the
  derived (smaller) inertia 4 ms let the wheels sink 21 um (0.24 % slow), hence 3 ms (>= 2 timesteps). Two sliders (front and back) are small low-friction spheres 0.1 mm above the
  wheel contact plane with soft, damped contacts, so the robot rests on its wheels and tips onto a slider
  by well under 1 degree under drive torque instead of lifting (priority 1 makes the robot's friction
  values win over the floor's). Elliptic friction cones: fewer micro-bounces on hard stops.
-->
<mujoco model="elisa3">
  <compiler angle="radian" autolimits="true"/>
  <!-- Constraint islands off (measured, `hiercon bench physics`): every robot is an island of its own with
       2-4 contacts, so the per-island bookkeeping costs more than it saves; one Newton solve over all of
       them is 1.04-1.08x / 1.01-1.06x / 1.17-1.19x faster for 1 / 3 / 10 robots (median CPU time, same
       process, three sessions). Results:
       bit-identical for one robot; for several, equal to the solver's tolerance, which contacts
       making and breaking amplify to ~0.2 mm over 3 s of random wheel steps, as much as a change of the
       solver tolerance does (tests/test_sim_physics_settings.py). Timestep 1 ms stays:
       2 ms would be 2x faster but rolls 0.1 % slower (the 3 ms wheel contacts are clamped to 2 timesteps;
       with the wheels' solimp d0 0.94 it is within 0.01 %: README, "What bounds the bare physics"). -->
  <option timestep="0.001" integrator="implicitfast" cone="elliptic">
    <flag island="disable"/>
  </option>

  <custom>
    <!-- wheel distance the firmware's odometry uses [m] (WHEEL_DIST; the ROS node and thesis use 41 mm) -->
    <numeric name="firmware_wheel_distance" data="0.0395"/>
  </custom>

  <default>
    <default class="elisa3">
      <geom contype="1" conaffinity="1" condim="3"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="1" mass="0"/>
      </default>
      <default class="wheel">
        <geom type="sphere" size="0.0045" friction="1.0 0.005 0.0001" priority="1" mass="0.001" solref="0.003 1" group="3"
              rgba="0.1 0.1 0.1 1"/>
        <joint type="hinge" axis="0 1 0" armature="5e-7" actuatorfrcrange="-5e-4 5e-4"/>
      </default>
      <default class="mass">
        <!-- mass-carrying parts: no contacts, not drawn (group 5), only their inertia counts -->
        <geom contype="0" conaffinity="0" group="5" rgba="0 0 0 0"/>
      </default>
      <default class="slider">
        <geom type="sphere" size="0.002" friction="0.1 0.005 0.0001" priority="1" mass="0" solref="0.02 1" rgba="0.8 0.8 0.8 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" childclass="elisa3">
      <!-- Mass distribution (see "Inertia" above): MuJoCo composes the chassis inertia from these geoms
           (no <inertial>): 37 g here + 2 x 1 g wheels = 39 g, centre of mass 15.0 mm up. -->
      <geom name="mass_pcb_main" class="mass" type="cylinder" size="0.025 0.0008" pos="0 0 0.006" mass="0.012"/>
      <geom name="mass_pcb_top" class="mass" type="cylinder" size="0.024 0.0008" pos="0 0 0.031" mass="0.006"/>
      <geom name="mass_battery" class="mass" type="box" size="0.012 0.008 0.003" pos="0 0 0.0218" mass="0.009"/>
      <geom name="mass_motor_left" class="mass" type="cylinder" size="0.0035 0.006" pos="0 0.012 0.0045"
            zaxis="0 1 0" mass="0.003"/>
      <geom name="mass_motor_right" class="mass" type="cylinder" size="0.0035 0.006" pos="0 -0.012 0.0045"
            zaxis="0 1 0" mass="0.003"/>
      <geom name="mass_standoff_1" class="mass" type="cylinder" size="0.0015 0.0115" pos="0.01414 0.01414 0.0185" mass="0.001"/>
      <geom name="mass_standoff_2" class="mass" type="cylinder" size="0.0015 0.0115" pos="-0.01414 0.01414 0.0185" mass="0.001"/>
      <geom name="mass_standoff_3" class="mass" type="cylinder" size="0.0015 0.0115" pos="-0.01414 -0.01414 0.0185" mass="0.001"/>
      <geom name="mass_standoff_4" class="mass" type="cylinder" size="0.0015 0.0115" pos="0.01414 -0.01414 0.0185" mass="0.001"/>
      <geom name="body" type="cylinder" size="0.025 0.015" pos="0 0 0.017" mass="0" rgba="0.85 0.85 0.9 1"/>
      <geom name="top" class="visual" type="cylinder" size="0.024 0.0005" pos="0 0 0.0325" rgba="0.2 0.5 0.9 1"/>
      <geom name="nose" class="visual" type="box" size="0.004 0.002 0.0006" pos="0.019 0 0.0332" rgba="0.9 0.2 0.2 1"/>
      <geom name="slider_front" class="slider" pos="0.018 0 0.0021"/>
      <geom name="slider_back" class="slider" pos="-0.018 0 0.0021"/>
      <site name="pose" pos="0 0 0" size="0.002" group="4"/>
      <site name="marker" pos="0 0 0.033" size="0.003" group="4"/>
      <body name="wheel_left" pos="0 0.020 0.0045">
        <joint name="wheel_left" class="wheel"/>
        <geom name="wheel_left_contact" class="wheel"/>
        <geom name="wheel_left_visual" class="visual" type="cylinder" size="0.0045 0.0015" zaxis="0 1 0"
              rgba="0.15 0.15 0.15 1"/>
      </body>
      <body name="wheel_right" pos="0 -0.020 0.0045">
        <joint name="wheel_right" class="wheel"/>
        <geom name="wheel_right_contact" class="wheel"/>
        <geom name="wheel_right_visual" class="visual" type="cylinder" size="0.0045 0.0015" zaxis="0 1 0"
              rgba="0.15 0.15 0.15 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- set-point = wheel angular speed [rad/s]; ctrlrange = the motor's top speed (0.6 m/s at the rim) -->
    <velocity name="left_p" joint="wheel_left" kv="9e-5" ctrlrange="-133.33 133.33"/>
    <velocity name="right_p" joint="wheel_right" kv="9e-5" ctrlrange="-133.33 133.33"/>
  </actuator>

  <sensor>
    <framepos name="pose_pos" objtype="site" objname="pose"/>
    <framequat name="pose_quat" objtype="site" objname="pose"/>
  </sensor>
</mujoco>
