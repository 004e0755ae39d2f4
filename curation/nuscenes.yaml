# Selection rules of SUP-NeRF on nuScenes (SPEC 4.1). Copy and edit to make your own.
#
# These defaults follow the authors' released preprocess (src/data_nuscenes.py), which produced
# the paper's object sets; where the paper's text reads otherwise, curation/nuscenes-paper.yaml
# holds the paper's reading (pass it with --recipe).
dataset: nuscenes
categories: [vehicle.car]
# Masks: the target mask is the car mask with the most lidar points in the GT box. Labels are
# whole class names: a pred_instance "labels" entry such as "car 97%" is parsed to "car" (the
# release tests the substring "car", which also matches "carrot"); a masks table gives "label".
mask_labels: [car]
# Score cut on every masks source. The release applies none to its pred_instance files, but
# those hold Detectron2's detections at its default 0.5 test threshold (the paper: Mask R-CNN,
# score >= 0.5), so on them this cut removes nothing; on a table from a detector run at a lower
# threshold it keeps what the paper describes. null: no cut (the release's literal behaviour).
min_mask_score: 0.5
daytime_max_log_hour: 18        # official code: log hour < 18
daytime_exclude_description: night
fully_in_image: true            # nuScenes BoxVisibility.ALL
max_occlusion: null
# ROI: release: the target mask's pixel count, kept if > 2500 (roi_measure: mask_pixels,
# roi_strict: true). Paper: "ROI no less than 2500 pixels", the area of the mask's box, >=
# (roi_measure: box_area, roi_strict: false).
min_roi_pixels: 2500
roi_measure: mask_pixels
roi_strict: true
# Box of the target mask for the IoU and fill tests (and the ROI crop): release: the detector's
# box of that mask (pred_instance "boxes", the masks table's optional "box" column; the mask's
# extent where the source has none) (mask_box: detector). Paper: the "mask outbox", the mask's
# extent (mask_box: extent).
mask_box: detector
min_mask_iou: 0.5               # IoU(that box, GT 2D box = extent of the projected 3D corners) >= 0.5
min_mask_fill: 0.5              # mask pixels / area of that box >= 0.5
max_mask_fill: null
max_distance: 40.0              # metres, camera to box centre, <= 40
min_depth: null
min_lidar_in_mask: 5            # lidar points in the target mask and the box (bottom 10 % removed), >= 5
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 5                  # pixels around the square ROI
