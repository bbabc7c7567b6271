<!-- KUKA LWR IV+ (LWR 4+): nominal description for simulation and the controller's model.
     Figures from shared/reference/lwr4plus.md. Joint frames: each at the previous one translated
     along z, no rotation at q = 0. Collision-free (contype/conaffinity 0). 1 ms step.
     Limits live here and only here: joint range (range), torque (actuator ctrlrange), speed
     (custom numeric max_speed, rad/s). protocol/robot.py reads them. -->
<mujoco model="lwr4plus">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <custom>
    <!-- max joint speed [rad/s]: 110, 110, 128, 128, 204, 184, 184 deg/s -->
    <numeric name="max_speed" data="1.919862 1.919862 2.234021 2.234021 3.560472 3.211406 3.211406"/>
  </custom>
  <default>
    <joint damping="0" armature="0" frictionloss="0" limited="true"/>
    <geom contype="0" conaffinity="0" rgba="1 0.5 0 1" density="0"/>
    <motor ctrllimited="true"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <inertial pos="0 0 0.0563907" quat="0.5 0.5 -0.5 0.5" mass="1.45916" diaginertia="0.00388174 0.00295708 0.00295708"/>
      <geom type="cylinder" size="0.07 0.055" pos="0 0 0.055" rgba="0.4 0.4 0.4 1"/>
      <body name="link1" pos="0 0 0.110">
        <joint name="A1" axis="0 0 1" range="-2.96706 2.96706"/>
        <inertial pos="0 0.0386931 0.151891" quat="-0.696437 0.122373 0.122373 0.696437" mass="2.59818" diaginertia="0.0143192 0.0140598 0.00483172"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.06"/>
        <body name="link2" pos="0 0 0.200">
          <joint name="A2" axis="0 -1 0" range="-2.0944 2.0944"/>
          <inertial pos="0 -0.0370809 0.0615321" quat="0.137096 0.693691 0.693688 -0.137095" mass="2.61292" diaginertia="0.0167507 0.0161827 0.00448841"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.06"/>
          <body name="link3" pos="0 0 0.200">
            <joint name="E1" axis="0 0 1" range="-2.96706 2.96706"/>
            <inertial pos="0 -0.0386931 0.151891" quat="0.696437 0.122373 -0.122373 0.696437" mass="2.59818" diaginertia="0.0143192 0.0140598 0.00483172"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.06"/>
            <body name="link4" pos="0 0 0.200">
              <joint name="A3" axis="0 1 0" range="-2.0944 2.0944"/>
              <inertial pos="0 0.0370809 0.0615321" quat="0.137095 -0.693688 0.693691 0.137096" mass="2.61292" diaginertia="0.0167507 0.0161827 0.00448841"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.06"/>
              <body name="link5" pos="0 0 0.200">
                <joint name="A4" axis="0 0 1" range="-2.96706 2.96706"/>
                <inertial pos="0.000424356 0.0295884 0.110885" quat="-0.693561 0.160821 0.152957 0.685357" mass="1.94073" diaginertia="0.00994831 0.00893415 0.00300977"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.19" size="0.055"/>
                <body name="link6" pos="0 0 0.190">
                  <joint name="A5" axis="0 -1 0" range="-2.0944 2.0944"/>
                  <inertial pos="-1.50692e-06 -0.0139838 -0.00115913" quat="-0.479635 -0.519656 0.478758 0.520288" mass="1.27744" diaginertia="0.0028614 0.00246613 0.00232355"/>
                  <geom type="sphere" size="0.06"/>
                  <body name="link7" pos="0 0 0.078">
                    <joint name="A6" axis="0 0 1" range="-2.96706 2.96706"/>
                    <inertial pos="0 0 -0.00866882" quat="-0.270598 0.653281 0.270598 0.653281" mass="0.0698888" diaginertia="4.69429e-05 2.5223e-05 2.5223e-05"/>
                    <geom type="cylinder" size="0.04 0.01" pos="0 0 -0.01" rgba="0.3 0.3 0.3 1"/>
                    <site name="flange" pos="0 0 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="A1" joint="A1" ctrlrange="-176 176"/>
    <motor name="A2" joint="A2" ctrlrange="-176 176"/>
    <motor name="E1" joint="E1" ctrlrange="-100 100"/>
    <motor name="A3" joint="A3" ctrlrange="-100 100"/>
    <motor name="A4" joint="A4" ctrlrange="-100 100"/>
    <motor name="A5" joint="A5" ctrlrange="-38 38"/>
    <motor name="A6" joint="A6" ctrlrange="-38 38"/>
  </actuator>
</mujoco>
