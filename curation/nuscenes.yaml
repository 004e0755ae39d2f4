# Selection rules of SUP-NeRF on nuScenes (SPEC 4.1). Copy and edit to make your own.
dataset: nuscenes
categories: [vehicle.car]
mask_labels: [car]
min_mask_score: 0.5
daytime_max_log_hour: 18        # official code: log hour < 18
daytime_exclude_description: night
fully_in_image: true            # nuScenes BoxVisibility.ALL
max_occlusion: null
min_roi_pixels: 2500            # area of the target mask's box
min_mask_iou: 0.5               # IoU(mask box, GT 2D box)
min_mask_fill: 0.5              # mask area / mask box area
max_mask_fill: null
max_distance: 40.0              # metres, camera to box centre
min_depth: null
min_lidar_in_mask: 5
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 5                  # pixels around the square ROI
