<!--
  The 2-DoF tool-tissue probing rig (structure only).

  World frame: x = tool axis (the knife moves +x into the phantom), y = tissue axis, z up; the table top
  is z = 0. Every physical number (masses, inertias, friction, gear, contact parameters, positions that
  depend on the travel, the camera's field of view) is written by haptic_env/sim/model.py from
  haptic_env/params.py; values left here are placeholders that the builder overwrites.
  The phantom's columns, springs and the display strips are added by haptic_env/sim/phantom.py.
-->
<mujoco model="probing_rig">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="implicitfast" solver="Newton" iterations="30" ls_iterations="10"
          gravity="0 0 -9.81">
    <flag warmstart="enable"/>
  </option>
  <visual>
    <!-- Coarser tessellation than MuJoCo's defaults (numquads 4, numslices 28, numstacks 16): a box face is one
         quad, a capsule or cylinder 16 x 8 facets. Mesa's software rasteriser spends most of a frame setting up
         triangles (the knife edge's capsule, 4 pixels in the frame, cost 0.17 ms of it); a 128 px frame takes
         about 0.48x the time. Lighting is per vertex, so pixels move by at most 2 grey levels in the nominal
         view (up to 4 on a few pixels of the knife edge's outline); the default vision model scores within one
         validation image on data sets rendered either way (README). -->
    <quality shadowsize="0" offsamples="0" numquads="1" numslices="16" numstacks="8"/>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.30 0.30 0.30" specular="0.02 0.02 0.02"/>
    <map znear="0.01" zfar="50"/>
  </visual>

  <asset>
    <texture name="table_tex" type="2d" builtin="checker" rgb1="0.16 0.17 0.19" rgb2="0.19 0.20 0.22"
             width="64" height="64"/>
    <material name="table" texture="table_tex" texrepeat="8 8" reflectance="0"/>
    <material name="steel" rgba="0.55 0.57 0.60 1" specular="0.6" shininess="0.6"/>
    <material name="sensor" rgba="0.20 0.22 0.25 1"/>
    <material name="rail" rgba="0.30 0.31 0.33 1"/>
    <material name="clamp" rgba="0.12 0.30 0.55 1"/>
    <material name="phantom" rgba="0.93 0.82 0.74 1"/>
    <!-- surface finishes for domain randomisation (haptic_env/sim/randomisation.py); the last is held out -->
    <texture name="speckle_fine" type="2d" builtin="flat" mark="random" random="0.04" rgb1="1 1 1"
             markrgb="0.75 0.75 0.75" width="128" height="128"/>
    <texture name="speckle_coarse" type="2d" builtin="flat" mark="random" random="0.15" rgb1="1 1 1"
             markrgb="0.82 0.82 0.82" width="32" height="32"/>
    <texture name="bands" type="2d" builtin="gradient" rgb1="1 1 1" rgb2="0.78 0.78 0.78" width="64" height="64"/>
    <texture name="grid_heldout" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.55 0.55 0.55"
             width="16" height="16"/>
    <material name="phantom_speckle_fine" texture="speckle_fine" rgba="0.93 0.82 0.74 1"/>
    <material name="phantom_speckle_coarse" texture="speckle_coarse" texrepeat="2 2" rgba="0.93 0.82 0.74 1"/>
    <material name="phantom_bands" texture="bands" rgba="0.93 0.82 0.74 1"/>
    <material name="phantom_grid_heldout" texture="grid_heldout" texrepeat="3 3" rgba="0.93 0.82 0.74 1"/>
  </asset>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0.02 -0.05 0.6" dir="0 0.08 -1" diffuse="0.40 0.40 0.40" specular="0.1 0.1 0.1" castshadow="false"/>
    <geom name="table" type="plane" size="0.2 0.2 0.01" material="table" contype="0" conaffinity="0"/>
    <geom name="tool_rail" class="visual" type="box" pos="-0.06 0 0.001" size="0.05 0.006 0.001" material="rail"/>

    <camera name="top" mode="fixed" pos="0 0 0.3" xyaxes="0 -1 0 1 0 0" fovy="12"/>

    <body name="tool_carriage" pos="0 0 0">
      <joint name="tool" type="slide" axis="1 0 0"/>
      <geom name="tool_slider" class="visual" type="box" pos="-0.07 0 0.006" size="0.012 0.010 0.004" material="rail"/>
      <body name="ft_body" pos="-0.045 0 0.010">
        <geom name="ft_housing" class="visual" type="cylinder" size="0.015 0.006" euler="0 1.5708 0" material="sensor"/>
        <body name="knife" pos="0 0 0">
          <site name="ft_site" pos="0 0 0" size="0.002"/>
          <geom name="knife_blade" class="visual" type="box" pos="0.024 0 -0.006" size="0.021 0.0004 0.003" material="steel"/>
          <geom name="knife_edge" type="capsule" fromto="0 0 -0.0095 0 0 -0.0025" size="0.0005" material="steel"
                contype="1" conaffinity="2" condim="3"/>
        </body>
      </body>
    </body>

    <body name="tissue_carriage" pos="0 0 0">
      <joint name="tissue" type="slide" axis="0 1 0"/>
      <body name="phantom" pos="0 0 0"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="tool_motor" joint="tool" gear="1"/>
    <motor name="tissue_motor" joint="tissue" gear="1"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
    <!-- ground truth: the number of the knife's contacts and their net force, first component = world x
         (bit-identical to summing mj_contactForce over them, RigModel.knife_contact_force; one read per step) -->
    <contact name="knife_contact" geom1="knife_edge" data="found force" reduce="netforce"/>
  </sensor>
</mujoco>
