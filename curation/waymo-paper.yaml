# The paper's reading of the Waymo selection rules (its section on data preparation):
# "ROI no less than 2500 pixels" = the area of the target mask's box >= 2500, and "an IoU of no
# less than 0.5 between its mask outbox and the 2D box" = the mask's extent. The published object
# sets came from the release's code instead: curation/waymo.yaml (the default) follows it.
dataset: waymo
# TYPE_VEHICLE covers cars, vans, trucks and buses. The paper keeps car-sized vehicles only:
# a box counts as a car only within these limits; larger ones fail the category rule.
categories: [TYPE_VEHICLE]
max_box_length: 6.0             # metres, lidar_box size.x
max_box_height: 2.5             # metres, lidar_box size.z
mask_labels: [car]              # whole class names of the masks table's "label"
min_mask_score: 0.5             # score cut on every masks source (null: none)
daytime_time_of_day: Day        # stats component time_of_day of the frame
daytime_max_log_hour: null
daytime_exclude_description: null
fully_in_image: true            # no projected 3D box corner outside the image (all in front)
max_occlusion: null
# ROI: release: the target mask's pixel count, kept if > 2500; paper: the area of the mask's box, >= 2500.
min_roi_pixels: 2500
roi_measure: box_area        # the area of the target mask's box
roi_strict: false            # "no less than": >=
# Box of the target mask for the IoU and fill tests: release: the detector's box (the masks
# table's optional "box" column; the mask's extent where it has none); paper: the mask's extent.
mask_box: extent             # the "mask outbox": the mask's extent
min_mask_iou: 0.5               # IoU(that box, GT 2D box = extent of the projected 3D corners) >= 0.5
min_mask_fill: 0.5              # mask pixels / area of that box >= 0.5 ...
max_mask_fill: null             # the paper states no upper bound on the fill
max_distance: 40.0              # metres, camera to box centre, <= 40
min_depth: null
min_lidar_in_mask: 10           # TOP lidar (return 1) points inside the box and the target mask, >= 10
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 15                 # pixels around the square ROI
