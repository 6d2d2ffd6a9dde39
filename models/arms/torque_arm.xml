<!-- A 5-DoF arm with torque motors (ctrl in N·m, ranges from ±150 at the shoulder to ±10 at
     the wrist roll), gravity on, and the tool flange site `attachment_site`. Written for the
     offbpg reach task's tests; MuJoCo 2.2. -->
<mujoco model="torque_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81"/>
  <size njmax="60" nconmax="30"/>
  <default>
    <joint damping="2" armature="0.05"/>
    <geom rgba="0.6 0.65 0.7 1"/>
    <motor ctrllimited="true"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.1" rgba="0.85 0.85 0.85 1"/>
    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" size="0.09 0.05" pos="0 0 0.05" mass="6"/>
      <body name="turret" pos="0 0 0.1">
        <joint name="yaw" axis="0 0 1" range="-2.9 2.9"/>
        <geom name="turret" type="cylinder" size="0.065 0.05" pos="0 0 0.05" mass="3"/>
        <body name="upper_arm" pos="0 0 0.14">
          <joint name="shoulder" axis="0 1 0" range="-1.9 1.9"/>
          <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0 0.4" size="0.045" mass="4"/>
          <body name="forearm" pos="0 0 0.4">
            <joint name="elbow" axis="0 1 0" range="-2.6 2.6" damping="1"/>
            <geom name="forearm" type="capsule" fromto="0 0 0 0 0 0.34" size="0.035" mass="2.5"/>
            <body name="wrist" pos="0 0 0.34">
              <joint name="wrist_pitch" axis="0 1 0" range="-2.0 2.0" damping="0.5" armature="0.02"/>
              <geom name="wrist" type="capsule" fromto="0 0 0 0 0 0.08" size="0.03" mass="0.8"/>
              <body name="flange" pos="0 0 0.08">
                <joint name="wrist_roll" axis="0 0 1" range="-3 3" damping="0.2" armature="0.01"/>
                <geom name="flange" type="cylinder" size="0.035 0.01" pos="0 0 0.01" mass="0.3"/>
                <geom name="tool" type="box" size="0.01 0.03 0.02" pos="0 0.03 0.04" mass="0.1"/>
                <site name="attachment_site" pos="0 0.03 0.06" size="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.4 0 0.5">
      <geom name="target" type="sphere" size="0.02" contype="0" conaffinity="0" rgba="0.9 0.2 0.2 0.6"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="yaw" joint="yaw" ctrlrange="-80 80"/>
    <motor name="shoulder" joint="shoulder" ctrlrange="-150 150"/>
    <motor name="elbow" joint="elbow" ctrlrange="-80 80"/>
    <motor name="wrist_pitch" joint="wrist_pitch" ctrlrange="-20 20"/>
    <motor name="wrist_roll" joint="wrist_roll" ctrlrange="-10 10"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.3 1.2 0.9 0"/>
  </keyframe>
</mujoco>
