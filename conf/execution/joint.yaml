# The paper's decentralized execution: every agent acts at each step from its own observation; the joint
# action is solved in OpenDSS before it is carried out, and an agent whose action was refused backs off.
turns: false
fill: none
phase_screen: false
