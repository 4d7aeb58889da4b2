<!-- Suite "tabletop": a red and a blue cube (4 cm, 50 g) on the shared
     world of gantry_table.xml. Cube poses are set per initial state. -->
<mujoco model="gcvla-tabletop">
  <include file="gantry_table.xml"/>
  <worldbody>
    <body name="cube_red" pos="0 0 0.02">
      <freejoint name="cube_red"/>
      <geom name="cube_red" class="cube" rgba="0.78 0.16 0.16 1"/>
    </body>
    <body name="cube_blue" pos="0.1 0 0.02">
      <freejoint name="cube_blue"/>
      <geom name="cube_blue" class="cube" rgba="0.16 0.31 0.82 1"/>
    </body>
  </worldbody>
</mujoco>
