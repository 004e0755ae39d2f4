# Selection rules of SUP-NeRF on Waymo Open Dataset v2 (SPEC 4.1, Waymo column). Copy and edit to make your own.
dataset: waymo
# TYPE_VEHICLE covers cars, vans, trucks and buses. The paper keeps car-sized vehicles only:
# a box counts as a car only within these limits; larger ones fail the category rule.
categories: [TYPE_VEHICLE]
max_box_length: 6.0             # metres, lidar_box size.x
max_box_height: 2.5             # metres, lidar_box size.z
mask_labels: [car]
min_mask_score: 0.5
daytime_time_of_day: Day        # stats component time_of_day of the frame
daytime_max_log_hour: null
daytime_exclude_description: null
fully_in_image: true            # no projected 3D box corner outside the image (all in front)
max_occlusion: null
min_roi_pixels: 2500            # area of the target mask's box
min_mask_iou: 0.5               # IoU(mask box, GT 2D box = extent of the projected 3D corners)
min_mask_fill: 0.5              # mask area / mask box area
max_mask_fill: null             # the authors' code also drops fill >= 0.7; set 0.7 to follow it
max_distance: 40.0              # metres, camera to box centre
min_depth: null
min_lidar_in_mask: 10           # TOP lidar (return 1) points inside the box and the target mask
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 15                 # pixels around the square ROI
