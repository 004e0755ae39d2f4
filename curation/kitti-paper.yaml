# The paper's reading of the KITTI selection rules (its section on data preparation):
# "ROI no less than 2500 pixels" = the area of the target mask's box >= 2500, and "an IoU of no
# less than 0.5 between its mask outbox and the 2D box" = the mask's extent. The published object
# sets came from the release's code instead: curation/kitti.yaml (the default) follows it.
dataset: kitti
categories: [Car]
# Masks: labels are whole class names ("car 97%" in a pred_instance file is "car"; the
# release's substring test would also take "carrot"). The release's KITTI masks are read from
# <root>/training/pred_instance/<frame>.json + <frame>_<k>.png (--masks that folder).
mask_labels: [car]
# Score cut on every masks source; the release applies none, but its pred_instance files hold
# Detectron2's detections at the 0.5 test threshold, so this removes nothing there. null: no cut.
min_mask_score: 0.5
daytime_max_log_hour: null      # KITTI is daytime only: no daytime rule
daytime_exclude_description: null
fully_in_image: false           # replaced by max_truncation (its removals counted as "truncation")
max_truncation: 0.0             # label truncation must be 0: the object wholly inside the image
max_occlusion: 2                # label occluded < 3 (3 = unknown)
# ROI: paper: "ROI no less than 2500 pixels" (the release: mask pixels > 1600).
min_roi_pixels: 2500
roi_measure: box_area        # the area of the target mask's box
roi_strict: false            # "no less than": >=
# Box of the target mask for the IoU and fill tests: release: the detector's box (the mask's
# extent where the masks source has none); paper: the mask's extent ("mask outbox").
mask_box: extent             # the "mask outbox": the mask's extent
min_mask_iou: 0.5               # IoU(that box, label bbox) >= 0.5
min_mask_fill: 0.5              # mask pixels / area of that box >= 0.5
max_mask_fill: null             # the paper states no upper bound on the fill
max_distance: 40.0              # metres, camera to box centre, <= 40
min_depth: null                 # the paper states no depth bound (the release keeps z > 3 m)
min_lidar_in_mask: 10           # lidar points in the target mask and the box (bottom 10 % removed), >= 10
lidar_bottom_crop: 0.1          # share of the box height removed at the bottom before counting
crop_margin: 15                 # pixels around the square ROI
