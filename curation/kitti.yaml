# Selection rules of SUP-NeRF on KITTI (SPEC 4.1). Copy and edit to make your own.
dataset: kitti
categories: [Car]
mask_labels: [car]
min_mask_score: 0.5
daytime_max_log_hour: null      # KITTI is daytime only: no daytime rule
daytime_exclude_description: null
fully_in_image: false           # replaced by max_truncation, which the rules check first
max_truncation: 0.0             # label truncation must be 0: the object wholly inside the image
max_occlusion: 2                # label occluded < 3 (3 = unknown)
min_roi_pixels: 1600            # area of the target mask's box; the authors' code (the paper says 2500)
min_mask_iou: 0.5               # IoU(mask box, label bbox)
min_mask_fill: 0.5              # mask area / mask box area
max_mask_fill: null
max_distance: 40.0              # metres, camera to box centre
min_depth: 3.0                  # box centre camera z must be > 3 m
min_lidar_in_mask: 10
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 15                 # pixels around the square ROI
