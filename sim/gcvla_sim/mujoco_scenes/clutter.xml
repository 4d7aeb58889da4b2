<!-- Suite "clutter": four cubes (red, blue, yellow, purple; 4 cm, 50 g) on
     the shared world of gantry_table.xml. Cube poses are set per initial
     state. -->
<mujoco model="gcvla-clutter">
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
    <body name="cube_yellow" pos="-0.1 0 0.02">
      <freejoint name="cube_yellow"/>
      <geom name="cube_yellow" class="cube" rgba="0.88 0.8 0.16 1"/>
    </body>
    <body name="cube_purple" pos="0 0.1 0.02">
      <freejoint name="cube_purple"/>
      <geom name="cube_purple" class="cube" rgba="0.59 0.24 0.73 1"/>
    </body>
  </worldbody>
</mujoco>
