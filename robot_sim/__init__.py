"""The MuJoCo robot server: an iCub upper body built from the kinematic tables."""
