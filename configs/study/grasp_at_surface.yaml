# Goal pose at the grasp itself: the end-effector face touches the fruit (Bac 2015 Fig. 2, "sucks the
# fruit surface") instead of the default 2 cm pre-grasp standoff.
goal: {standoff: 0.0}
