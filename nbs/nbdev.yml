project:
  output-dir: _docs

website:
  title: "epipolar_sfm"
  site-url: "https://epipolar-sfm.github.io/epipolar_sfm"
  description: "Epipolar geometry based learning of multi-view depth and ego-motion (Prasad, Das, Bhowmick, ICVGIP 2018), reproduced as a literate nbdev package"
  repo-branch: main
  repo-url: "https://github.com/epipolar-sfm/epipolar_sfm"
